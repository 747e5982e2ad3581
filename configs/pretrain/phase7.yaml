# Reproduces phase 7 of the shipped front-end weights: from phase 6, more steps.
# Stopped by max_minutes at step 2,386 of the 2,600 planned; stop it there to match.
# Historically init_weights was the then-shipped avio/weights/frontend_cpu.safetensors,
# i.e. the previous phase's export; here the phases chain through runs/.
# Run: python scripts/pretrain.py --config configs/pretrain/phase7.yaml
data: [data/synth_train, data/synth_train_752]
out: runs/frontend_pretrain_p7
preset: cpu
steps: 2600
lr: 5.0e-05
weight_decay: 0.0001
grad_clip: 10.0
clip_len: 5
crop: [352, 224]
scale: [0.5, 0.47]
max_stride: 2
seed: 7
checkpoint_every: 50
log_every: 1
max_minutes: 80.0
export: runs/phase7_latest.safetensors
resume: false
init_weights: runs/phase6_latest.safetensors
phase_name: phase7 (init from phase6, same data and recipe, more steps)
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
