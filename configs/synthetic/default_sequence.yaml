# Reproduces the built-in default sequence of run_sequence.py (euroc_like, 20 s, seed 0).
# Run: python scripts/make_synthetic.py --config configs/synthetic/default_sequence.yaml
out: data/default_sequence
preset: euroc_like
seconds: 20.0
seed: 0
workers: 1
knobs:
  width: 752
  height: 480
  scene: null
  texture_set: all
  texture_size: 512
  contrast: 1.0
  light_level: 1.0
  light_change: 0.0
  light_period_s: 8.0
  aggressiveness: 1.0
  image_noise: 1.5
  blur_sigma: 0.0
  exposure_ms: 0.0
  vignetting: 0.25
  imu_noise: 1.0
  imu_bias: 1.0
  imu_sampling: instant
