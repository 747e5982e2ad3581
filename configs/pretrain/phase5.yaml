# Reproduces phase 5 of the shipped front-end weights: from phase 3, + 752x480 data.
# Stopped by max_minutes at step 1,713 of the 2,400 planned; stop it there to match.
# Historically init_weights was the then-shipped avio/weights/frontend_cpu.safetensors,
# i.e. the previous phase's export; here the phases chain through runs/.
# Run: python scripts/pretrain.py --config configs/pretrain/phase5.yaml
data: [data/synth_train, data/synth_train_752]
out: runs/frontend_pretrain_p5
preset: cpu
steps: 2400
lr: 0.0001
weight_decay: 0.0001
grad_clip: 10.0
clip_len: 5
crop: [352, 224]
scale: null
max_stride: 2
seed: 5
checkpoint_every: 50
log_every: 1
max_minutes: 72.0
export: runs/phase5_latest.safetensors
resume: false
init_weights: runs/phase3_latest.safetensors
phase_name: phase5 (init from phase3, 376x240 + 752x480 data)
threads: 2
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
