# Reproduces the MH_01 row of the odometry table: learned and KLT, median of seeds 0-9.
# Keys are scripts/eval_odometry.py's options (underscores); tracking: avio.vio.visual_odometry.VoConfig.
# Run: python scripts/eval_odometry.py --config configs/eval/odometry_mh01_seeds10.yaml
data:
  - ../shared/data/euroc/MH_01_easy_frames_100-699
frontend: [learned, klt]
seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
json: outputs/eval_odometry_mh01.json
weights: null            # null: the shipped weights
iterations: 1
input_size: null         # null: the weights' own (376x240)
encoder_runtime: torch   # the table predates the ONNX encoder and edge reuse (docs/speed.md)
edge_reuse_px: 0.0
start: 0
max_frames: null
out: outputs/eval_odometry
threads: 2
tracking:                # VoConfig fields; the rest keep their defaults
  patches_per_frame: 48
  updates: 1
  confidence_power: null # null: the front end's own (learned 3, KLT and oracle 1)
