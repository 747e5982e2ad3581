# Reproduces phase 3 of the shipped front-end weights: from phase 2, 5 unrolled updates.
# It ran until max_minutes stopped it at step 2,057 of the 2,400 planned (the schedule
# spans all 2,400); stop it there to get the same step count.
# Historically init_weights was the then-shipped avio/weights/frontend_cpu.safetensors,
# i.e. the previous phase's export; here the phases chain through runs/.
# Run: python scripts/pretrain.py --config configs/pretrain/phase3.yaml
data: [data/synth_train]
out: runs/frontend_pretrain_p3
preset: cpu
steps: 2400
lr: 0.0001
weight_decay: 0.0001
grad_clip: 10.0
clip_len: 5
crop: [320, 192]
scale: null
max_stride: 2
seed: 2
checkpoint_every: 50
log_every: 1
max_minutes: 100.0
export: runs/phase3_latest.safetensors
resume: false
init_weights: runs/phase2_latest.safetensors
phase_name: phase3 (init from phase2)
threads: 1
settings:
  n_updates: 5
  use_ba: true
  ba_iters: 2
  n_fixed: 2
  pose_weight: 10.0
  conf_weight: 1.0
  max_init_epe_px: 24.0
  loss_clamp_px: 32.0
  loss_clamp_rad: 0.2
  loss_clamp_m: 0.5
  gradient_fraction: 0.67
  perturbation: {rot_deg: 2.0, trans_m: 0.1, log_inv_depth: 0.4}
