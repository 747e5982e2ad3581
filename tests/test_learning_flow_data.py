"""Clip reader: a tiny rendered plane sequence in the synthetic ASL layout round-trips exactly."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from helpers.plane import K_TEST, write_plane_sequence

from avio.data.sequence import open_sequence
from avio.errors import ConfigError, DataError, GroundTruthError
from avio.geometry.projection import reproject_with_depth
from avio.learning.flow_data import ClipDataset, find_sequences, load_depth, read_flow_sequence


@pytest.fixture(scope="module")
def plane_seq(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_plane_sequence(tmp_path_factory.mktemp("plane") / "seq0")


def test_reader_poses_and_calibration(plane_seq: Path) -> None:
    seq = read_flow_sequence(plane_seq)
    assert len(seq) == 8 and seq.width == 160 and seq.height == 96
    np.testing.assert_allclose(seq.intrinsics, K_TEST)
    assert seq.T_bc[0, 3] == pytest.approx(0.02)
    # rotations orthonormal, positions on the written trajectory (z = 0.5 s)
    eye = np.einsum("nji,njk->nik", seq.R_wb, seq.R_wb)
    np.testing.assert_allclose(eye, np.broadcast_to(np.eye(3), eye.shape), atol=1e-9)
    s = (seq.t_ns - 1_000_000_000) * 1e-9
    np.testing.assert_allclose(seq.t_wb[:, 2], 0.5 * s, atol=1e-9)


def test_gt_reprojection_lands_on_same_texture(plane_seq: Path) -> None:
    """Ground-truth depth + poses move a pixel onto the same intensity in another frame."""
    ds = ClipDataset(find_sequences(plane_seq.parent), clip_len=3, size=4, augment=False)
    clip = ds[0]
    uv = torch.tensor([[40.0, 30.0], [80.0, 50.0], [100.0, 60.0], [60.0, 40.0]])
    src = torch.zeros(4, dtype=torch.long)
    dst = torch.full((4,), 2, dtype=torch.long)
    inv_d = 1.0 / clip.depth[0, uv[:, 1].long(), uv[:, 0].long()]
    uv2, front, _ = reproject_with_depth(clip.R_wb.double(), clip.t_wb.double(),
                                         clip.T_bc.double(), clip.intrinsics.double(), uv.double(),
                                         inv_d.double(), src, dst)
    assert bool(front.all())
    img0, img2 = clip.images[0].numpy().astype(float), clip.images[2].numpy().astype(float)
    moved = (uv2 - uv.double()).norm(dim=-1)
    assert float(moved.min()) > 1.0  # the camera really moved
    for (u, v), (u2, v2) in zip(uv.tolist(), uv2.tolist(), strict=True):
        patch = cv2.getRectSubPix(img2.astype(np.float32), (1, 1), (u2, v2))[0, 0]
        assert abs(patch - img0[int(v), int(u)]) < 6.0  # 8-bit rounding + mm depth


def test_clips_are_deterministic_and_cropped(plane_seq: Path) -> None:
    seqs = find_sequences(plane_seq.parent)
    a = ClipDataset(seqs, 4, 10, seed=3, crop=(128, 64))[5]
    b = ClipDataset(seqs, 4, 10, seed=3, crop=(128, 64))[5]
    assert a.images.shape == (4, 64, 128) and a.depth.shape == (4, 64, 128)
    assert torch.equal(a.images, b.images) and torch.equal(a.intrinsics, b.intrinsics)
    assert float(a.intrinsics[2]) <= K_TEST[2]


def test_bad_inputs_raise(tmp_path: Path, plane_seq: Path) -> None:
    with pytest.raises(DataError):
        read_flow_sequence(tmp_path)
    with pytest.raises(DataError):
        find_sequences(tmp_path)
    with pytest.raises(DataError):
        ClipDataset(find_sequences(plane_seq.parent), clip_len=50, size=1)
    bad = write_plane_sequence(tmp_path / "bad", n_frames=3)
    gt = bad / "mav0" / "state_groundtruth_estimate0" / "data.csv"
    lines = gt.read_text().splitlines()
    gt.write_text("\n".join(lines[:5]) + "\n")  # ground truth ends before the frames
    with pytest.raises(GroundTruthError):
        read_flow_sequence(bad)


@pytest.mark.slow
def test_agrees_with_the_shared_reader_on_generated_data(tmp_path: Path) -> None:
    """Images, depth, calibration and frame times equal ``avio.data.sequence.open_sequence``."""
    repo = Path(__file__).resolve().parents[1]
    out = tmp_path / "gen"
    cmd = [sys.executable, str(repo / "scripts" / "make_synthetic.py"), "--out", str(out),
           "--seconds", "1", "--seed", "3", "--width", "160", "--height", "96", "--no-progress",
           "--workers", "1"]
    res = subprocess.run(cmd, cwd=repo, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    mine = read_flow_sequence(out)
    with open_sequence(out) as seq:
        assert len(seq) == len(mine)
        np.testing.assert_array_equal(seq.frame_times_ns, mine.t_ns)
        np.testing.assert_allclose(seq.T_bc, mine.T_bc)
        np.testing.assert_allclose(seq.camera.intrinsics, mine.intrinsics)
        for i in (0, len(mine) - 1):
            f = seq.frame(i)
            clip_img = cv2.imread(str(mine.image_paths[i]), cv2.IMREAD_GRAYSCALE)
            np.testing.assert_array_equal(f.image, clip_img)
            np.testing.assert_allclose(f.depth, load_depth(mine.depth_paths[i]), atol=1e-3)


def test_shrunk_clips_keep_ground_truth_consistent(plane_seq: Path) -> None:
    """A clip shrunk by the scale augmentation still reprojects onto the same texture."""
    seqs = find_sequences(plane_seq.parent)
    full = ClipDataset(seqs, 3, 4, augment=False, max_stride=1)[0]
    ds = ClipDataset(seqs, 3, 4, augment=False, max_stride=1, scale=(1.0, 0.5))
    clip = ds[0]
    h, w = full.images.shape[1:]
    sh, sw = clip.images.shape[1:]
    assert 0.5 * w - 1 <= sw < w and 0.5 * h - 1 <= sh < h
    f = sw / w
    np.testing.assert_allclose(clip.intrinsics[0].item(), full.intrinsics[0].item() * f,
                               rtol=1e-6)
    uv = torch.tensor([[40.0, 30.0], [80.0, 50.0], [100.0, 60.0], [60.0, 40.0]]) * f
    src = torch.zeros(4, dtype=torch.long)
    dst = torch.full((4,), 2, dtype=torch.long)
    inv_d = 1.0 / clip.depth[0, uv[:, 1].round().long(), uv[:, 0].round().long()]
    uv2, front, _ = reproject_with_depth(clip.R_wb.double(), clip.t_wb.double(),
                                         clip.T_bc.double(), clip.intrinsics.double(), uv.double(),
                                         inv_d.double(), src, dst)
    assert bool(front.all())
    img0 = clip.images[0].numpy().astype(np.float32)
    img2 = clip.images[2].numpy().astype(np.float32)
    for (u, v), (u2, v2) in zip(uv.tolist(), uv2.tolist(), strict=True):
        a = cv2.getRectSubPix(img0, (1, 1), (u, v))[0, 0]
        b = cv2.getRectSubPix(img2, (1, 1), (u2, v2))[0, 0]
        assert abs(a - b) < 6.0
    with pytest.raises(ConfigError, match="scale"):
        ClipDataset(seqs, 3, 4, scale=(1.5, 0.5))
