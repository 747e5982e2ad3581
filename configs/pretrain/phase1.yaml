# Reproduces phase 1 of the shipped front-end weights: from scratch, 376x240 data.
# Steps 0-250 ran with settings.n_fixed 1 and an unclamped flow loss, and phase 1 had no
# pose-loss clamp (loss_clamp_rad / loss_clamp_m .inf below); see docs/training_log.md.
# Run: python scripts/pretrain.py --config configs/pretrain/phase1.yaml
data: [data/synth_train]
out: runs/frontend_pretrain
preset: cpu
steps: 1300
lr: 0.0004
weight_decay: 0.0001
grad_clip: 10.0
clip_len: 5
crop: [256, 160]
scale: null
max_stride: 2
seed: 0
checkpoint_every: 50
log_every: 1
max_minutes: 103.0
export: runs/phase1_final.safetensors
resume: true
init_weights: null
phase_name: phase1
threads: 2
settings:
  n_updates: 3
  use_ba: true
  ba_iters: 2
  n_fixed: 2
  pose_weight: 10.0
  conf_weight: 1.0
  max_init_epe_px: 24.0
  loss_clamp_px: 32.0
  loss_clamp_rad: .inf
  loss_clamp_m: .inf
  gradient_fraction: 0.67
  perturbation: {rot_deg: 2.0, trans_m: 0.1, log_inv_depth: 0.4}
