# Reproduces phase 8 of the shipped front-end weights: from phase 7, + domain-varied data.
# Its perturbation is the command line's default (1.5 deg, 0.08 m, 0.3), smaller than
# phases 1-7's: the command that ran left it out (docs/training_log.md).
# Historically init_weights was the then-shipped avio/weights/frontend_cpu.safetensors,
# i.e. the previous phase's export; here the phases chain through runs/.
# Run: python scripts/pretrain.py --config configs/pretrain/phase8.yaml
data: [data/synth_train, data/synth_train_752, data/synth_train_varied]
out: runs/frontend_pretrain_p8
preset: cpu
steps: 2500
lr: 5.0e-05
weight_decay: 0.0001
grad_clip: 10.0
clip_len: 5
crop: [352, 224]
scale: [0.5, 0.47]
max_stride: 2
seed: 8
checkpoint_every: 50
log_every: 1
max_minutes: 82.0
export: runs/phase8_latest.safetensors
resume: true
init_weights: runs/phase7_latest.safetensors
phase_name: phase8 (init from phase7, + 16 domain-varied 752x480 sequences)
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
  perturbation: {rot_deg: 1.5, trans_m: 0.08, log_inv_depth: 0.3}
