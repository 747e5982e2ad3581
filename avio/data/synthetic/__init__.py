"""Synthetic EuRoC-style sequences: textured box scenes, smooth 6-DoF motion, exact IMU.

``generate_sequence(out_dir, preset, seconds, seed, **knobs)`` writes the ASL layout (cam0,
imu0, state_groundtruth_estimate0, plus depth0 and synthetic.yaml) and returns a summary.
"""

from avio.data.synthetic.generate import generate_sequence, plan_sequence
from avio.data.synthetic.knobs import Knobs
from avio.data.synthetic.presets import PRESETS, get_preset

__all__ = ["Knobs", "PRESETS", "generate_sequence", "get_preset", "plan_sequence"]
