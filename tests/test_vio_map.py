"""The map of a run (vio.keyframe_map) and its PLY file (data.ply): the round trip, and points
of a rendered run lying on the true surface."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from avio.data import open_sequence
from avio.data.ply import read_ply, write_ply
from avio.errors import ConfigError, DataError
from avio.frontend.oracle import OracleFrontend
from avio.geometry.projection import MIN_DEPTH
from avio.vio.keyframe_map import MapCollector, MapConfig
from avio.vio.run import combine_listeners, run_visual_inertial
from avio.vio.visual_inertial import VioConfig


def test_ply_round_trip_keeps_count_points_and_grey(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    xyz = rng.normal(size=(257, 3)) * 5
    grey = rng.integers(0, 256, 257).astype(np.uint8)
    path = write_ply(tmp_path / "sub" / "points.ply", xyz, grey, comments=("test",))
    head = path.read_bytes()[:200].decode("ascii", "replace")
    assert head.startswith("ply\nformat binary_little_endian 1.0\ncomment test\n")
    assert "element vertex 257\n" in head
    back, rgb = read_ply(path)
    assert back.shape == (257, 3) and rgb.shape == (257, 3)
    np.testing.assert_allclose(back, xyz, rtol=1e-6, atol=1e-6)  # float32 on disk
    assert (rgb == grey[:, None]).all()
    assert not list(path.parent.glob(".*.tmp"))  # written atomically: no temporary left


def test_ply_reads_ascii_and_refuses_other_layouts(tmp_path: Path) -> None:
    header = ("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
              "property float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n"
              "end_header\n")
    (tmp_path / "a.ply").write_text(header + "1 2 3 10 20 30\n-1 0.5 2 0 0 255\n")
    xyz, rgb = read_ply(tmp_path / "a.ply")
    np.testing.assert_allclose(xyz, [[1, 2, 3], [-1, 0.5, 2]])
    assert rgb.tolist() == [[10, 20, 30], [0, 0, 255]]
    (tmp_path / "b.ply").write_text(header.replace("property uchar blue\n", ""))
    with pytest.raises(DataError, match="expected vertices"):
        read_ply(tmp_path / "b.ply")
    with pytest.raises(ConfigError):
        MapConfig(min_observations=0)


def test_map_of_a_rendered_run_lies_on_the_true_surface(room_4s: Path) -> None:
    """Exact matches and the rendered IMU, whose noise is exactly the sensor.yaml's: the IMU
    model is taken as read (``imu_noise_scale`` 1). The default doubles the white noise for real
    IMUs; here that under-weights the IMU and the map's median depth error goes from 2.75 % to
    4.0 % (scale 1.004 against 0.999)."""
    collector = MapCollector()
    late = MapCollector()  # attached without sampling: reads each keyframe's image at the end
    with open_sequence(room_4s) as seq:
        result = run_visual_inertial(seq, OracleFrontend(seq), VioConfig(imu_noise_scale=1.0),
                                     progress=False, on_frame=combine_listeners(
                                         collector.on_frame, lambda i, tr: late.attach(tr)))
        retired = collector.n_points
        collector.finish()
        late.finish()
        reads = []
        image_at = lambda t_ns: reads.append(t_ns) or seq.image(  # noqa: E731
            int(seq.frame_times_ns.searchsorted(t_ns)))
        points = collector.points(image_at)
        assert reads == []  # every grey value was sampled while the tracker held the image
        late_points = late.points(image_at)
        assert len(reads) == late.keyframes and (late_points.grey == points.grey).all()
        assert seq.has_depth and result["init"] is not None
        depth_true = []
        for fid in np.unique(points.frame):
            sel = points.frame == fid
            frame = seq.frame(int(seq.frame_times_ns.searchsorted(points.t_ns[sel][0])))
            u, v = np.rint(points.uv[sel]).astype(int).T
            depth_true.append(frame.depth[v, u])
            assert (points.grey[sel] == frame.image[v, u]).all()
    assert 0 < retired < collector.n_points == len(points)  # retired ones, then the window's
    assert collector.keyframes == len(np.unique(points.frame)) and collector.keyframes >= 5
    assert (points.observations >= MapConfig().min_observations).all()
    assert (points.depth > MIN_DEPTH).all() and np.isfinite(points.xyz).all()
    rel = np.abs(points.depth - np.concatenate(depth_true)) / np.concatenate(depth_true)
    assert np.median(rel) < 0.03, np.median(rel)
    assert collector.points().grey is not None  # the grey values are remembered
