"""The rerun viewer (avio.viewer): a recording of a short run read back (entities, the camera
timeline), the one-line errors without a display or without rerun-sdk, and no rerun import
unless asked for."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from avio.data import open_sequence
from avio.data.ply import read_ply
from avio.errors import ConfigError
from avio.eval.trajectory import Trajectory
from avio.viewer import check_display, open_rerun
from avio.vio.keyframe_map import MapCollector
from avio.vio.run import make_frontend, run_visual_inertial

REPO = Path(__file__).resolve().parents[1]
ENTITIES = {"/world/camera", "/world/camera/image", "/world/camera/image/patches",
            "/world/trajectory", "/world/groundtruth", "/world/keyframes", "/world/points",
            "/timings/total", "/timings/frontend", "/timings/solver"}


@pytest.fixture
def one_thread() -> object:
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _read_rrd(path: Path) -> tuple[dict[str, int], list[int], list[int]]:
    """Rows per entity, and the camera and frame timelines of the images."""
    reader = pytest.importorskip("rerun.chunk").RrdReader
    rows: dict[str, int] = {}
    camera, frame = [], []
    for chunk in reader(path).stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
        if chunk.entity_path == "/world/camera/image" and not chunk.is_static:
            batch = chunk.to_record_batch()
            camera += batch.column("camera").cast("int64").to_pylist()
            frame += batch.column("frame").to_pylist()
    return rows, camera, frame


def test_recording_of_a_short_run_reads_back(room_4s: Path, tmp_path: Path,
                                             one_thread: object) -> None:
    pytest.importorskip("rerun")
    rrd = tmp_path / "run.rrd"
    collector = MapCollector()
    with open_sequence(room_4s) as seq:
        viewer = open_rerun(seq.camera, seq.T_bc, seq.image, collector, save=rrd)

        def on_frame(i: int, tracker: object) -> None:
            collector.on_frame(i, tracker)
            viewer.on_frame(i, tracker)

        result = run_visual_inertial(seq, make_frontend("learned"), max_frames=60,
                                     progress=False, on_frame=on_frame)
        collector.finish()
        viewer.finish(Trajectory(result["t_ns"], result["p_wb"], result["R_wb"]),
                      Trajectory.from_groundtruth(seq.groundtruth), "se3", collector.points().xyz)
        viewer.close()
        times = seq.frame_times_ns[:60]
    rows, camera, frame = _read_rrd(rrd)
    assert ENTITIES <= set(rows), sorted(rows)
    # one image per frame the tracker tracked (not the ones it left out as barely moved)
    assert len(camera) == len(set(camera)) == viewer.frames
    assert 10 < viewer.frames <= result["frames"] - result["skipped_frames"]
    assert set(camera) <= set(times.tolist())  # the camera clock: the frames' timestamps
    assert np.all(np.diff(camera) > 0) and times[frame].tolist() == camera
    assert rows["/world/trajectory"] == viewer.frames + 1  # per frame, then the final one
    assert rows["/world/points"] >= 2 and rows["/world/groundtruth"] == 1


def test_viewer_needs_a_display_on_linux() -> None:
    with pytest.raises(ConfigError, match="needs a display.*--rerun-save"):
        check_display({}, "linux")
    check_display({"DISPLAY": ":0"}, "linux")
    check_display({"WAYLAND_DISPLAY": "wayland-0"}, "linux")
    check_display({}, "darwin")


def test_viewer_without_a_display_is_one_line_and_exit_2(monkeypatch: pytest.MonkeyPatch,
                                                         capsys: pytest.CaptureFixture) -> None:
    from avio.cli import run_main
    from avio.commands.run_sequence import main

    for var in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    code = run_main(lambda: main(["--viewer", "--data", "no-such-folder", "--no-progress"]))
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("error: --viewer needs a display")


def test_missing_rerun_sdk_is_a_config_error(monkeypatch: pytest.MonkeyPatch,
                                             room_4s: Path) -> None:
    monkeypatch.setitem(sys.modules, "rerun", None)  # import rerun now fails as if absent
    monkeypatch.delitem(sys.modules, "avio.viewer.rerun_log", raising=False)
    with open_sequence(room_4s, stop=5) as seq, pytest.raises(ConfigError, match="rerun-sdk"):
        open_rerun(seq.camera, seq.T_bc, seq.image, save="unused.rrd")


def test_nothing_of_rerun_is_imported_unless_asked_for(tmp_path: Path) -> None:
    code = ("import sys, avio.commands.run_sequence as r, avio.viewer, avio.vio.keyframe_map; "
            "r.parse_args(['--no-plot']); print(json.dumps(sorted(m for m in sys.modules "
            "if m.split('.')[0] == 'rerun')))")
    # not from the checkout: ``-c`` puts the working folder first on sys.path, and a checkout's
    # avio/ has no compiled extension when the package is installed (as in CI)
    p = subprocess.run([sys.executable, "-c", "import json; " + code], cwd=tmp_path,
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout) == []


@pytest.mark.slow  # the main job as a script: ~15 s on 2 cores
def test_run_sequence_records_and_writes_the_map(room_4s: Path, tmp_path: Path) -> None:
    pytest.importorskip("rerun")
    out = tmp_path / "out"
    p = subprocess.run([sys.executable, "scripts/run_sequence.py", "--data", str(room_4s),
                        "--max-frames", "40", "--rerun-save", str(out / "run.rrd"),
                        "--threads", "1", "--no-progress", "--out", str(out)],
                       cwd=REPO, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    summary = json.loads((out / "summary.json").read_text())
    rows, camera, _ = _read_rrd(out / "run.rrd")
    assert {"/world/camera/image", "/world/trajectory", "/world/keyframes"} <= set(rows)
    assert len(camera) == summary["rerun"]["frames"] > 5
    assert (out / "map.png").stat().st_size > 10_000
    xyz, _ = read_ply(out / "points.ply")
    assert len(xyz) == summary["map"]["points"] > 0
