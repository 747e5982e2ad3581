# Reproduces the model card's full-resolution front-end numbers: 752x480 eval set, network at 752x480.
# Run: python scripts/eval_frontend.py --config configs/eval/frontend_synth_eval_752.yaml
data: [data/synth_eval_752]
frontend: [learned, klt]
weights: null
iterations: 1
input_size: [752, 480]
threads: 1
json: outputs/eval_frontend_752.json
protocol:
  clips_per_sequence: 8
  clip_len: 5
  patches: 48
  max_stride: 2
  max_init_epe_px: 24.0
  seed: 12345
  perturbation: {rot_deg: 1.5, trans_m: 0.08, log_inv_depth: 0.3}
