# Reproduces phase 9 of the shipped front-end weights: from phase 8, clean sets x2.
# Historically init_weights was the then-shipped avio/weights/frontend_cpu.safetensors,
# i.e. the previous phase's export; here the phases chain through runs/.
# Run: python scripts/pretrain.py --config configs/pretrain/phase9.yaml
data: [data/synth_train, data/synth_train_752, data/synth_train, data/synth_train_752, data/synth_train_varied]
out: runs/frontend_pretrain_p9
preset: cpu
steps: 2000
lr: 3.0e-05
weight_decay: 0.0001
grad_clip: 10.0
clip_len: 5
crop: [352, 224]
scale: [0.5, 0.47]
max_stride: 2
seed: 9
checkpoint_every: 50
log_every: 1
max_minutes: 66.0
export: runs/phase9_latest.safetensors
resume: false
init_weights: runs/phase8_latest.safetensors
phase_name: phase9 (init from phase8, clean sets x2 + varied x1, phase-7 perturbation)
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
