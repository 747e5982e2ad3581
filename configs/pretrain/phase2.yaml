# Reproduces phase 2 of the shipped front-end weights: from phase 1, larger crops.
# Run: python scripts/pretrain.py --config configs/pretrain/phase2.yaml
data: [data/synth_train]
out: runs/frontend_pretrain_p2
preset: cpu
steps: 1500
lr: 0.0002
weight_decay: 0.0001
grad_clip: 10.0
clip_len: 5
crop: [320, 192]
scale: null
max_stride: 2
seed: 1
checkpoint_every: 50
log_every: 1
max_minutes: 48.0
export: runs/phase2_latest.safetensors
resume: false
init_weights: runs/phase1_final.safetensors
phase_name: phase2 (init from phase1)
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
  loss_clamp_rad: 0.2
  loss_clamp_m: 0.5
  gradient_fraction: 0.67
  perturbation: {rot_deg: 2.0, trans_m: 0.1, log_inv_depth: 0.4}
