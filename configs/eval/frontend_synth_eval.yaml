# Reproduces the model card's held-out front-end table (docs/model_card.md): 376x240, learned and KLT.
# Run: python scripts/eval_frontend.py --config configs/eval/frontend_synth_eval.yaml
data: [data/synth_eval]
frontend: [learned, klt]
weights: null            # null: the shipped avio/weights/frontend_cpu.safetensors
iterations: 1
input_size: null         # null: the weights' own (376x240)
threads: 1
json: outputs/eval_frontend.json
protocol:
  clips_per_sequence: 8
  clip_len: 5
  patches: 48
  max_stride: 2
  max_init_epe_px: 24.0
  seed: 12345
  perturbation: {rot_deg: 1.5, trans_m: 0.08, log_inv_depth: 0.3}
