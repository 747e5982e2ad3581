"""Trajectory plot: a PNG with the expected size, written atomically, with and without GT."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from helpers.trajectories import spiral, transformed

from avio.eval.plot import plot_trajectory
from avio.eval.trajectory import Trajectory


def test_plot_with_and_without_groundtruth(tmp_path: Path) -> None:
    gt = spiral(200)
    est = Trajectory(*transformed(gt, 1))
    out = plot_trajectory(tmp_path / "plots" / "traj.png", est, gt, title="spiral")
    img = cv2.imread(str(out))
    assert img is not None and img.shape[1] > img.shape[0] > 300
    assert img.std() > 5  # something is drawn
    assert sorted(p.name for p in out.parent.iterdir()) == ["traj.png"]
    alone = cv2.imread(str(plot_trajectory(tmp_path / "alone.png", est)))
    assert alone is not None and alone.shape == img.shape  # same layout, different content
    assert not np.array_equal(alone, img)
