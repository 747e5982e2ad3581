"""Pre-training: ground-truth edges are exact, a few steps learn, resumable, DDP with gloo."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from helpers import load_script
from helpers.plane import write_plane_sequence

from avio.geometry.projection import reproject
from avio.learning.checkpoint import next_phase_name, phase_lineage, read_metadata
from avio.learning.edge_problem import Perturbation, TrainSettings, build_problem
from avio.learning.encoder import normalize_image
from avio.learning.flow_data import ClipDataset, find_sequences
from avio.learning.frontend_net import FrontendConfig, FrontendNet
from avio.learning.patchify import gradient_score
from avio.learning.pretrain import PretrainConfig, PretrainObjective, run_pretraining

REPO = Path(__file__).resolve().parents[1]
TINY = FrontendConfig("tiny", 128, 64, 8, 16, 24, 32, 12, 500)


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("pre")
    write_plane_sequence(root / "a", n_frames=8, seed=1)
    write_plane_sequence(root / "b", n_frames=8, seed=2)
    return root


def test_unperturbed_problem_reprojects_exactly(data: Path) -> None:
    clip = ClipDataset(find_sequences(data), 4, 3, crop=(128, 64), augment=False)[1]
    score = gradient_score(normalize_image(clip.images))
    zero = TrainSettings(perturbation=Perturbation(0.0, 0.0, 0.0))
    pb = build_problem(clip, score, 12, zero, torch.Generator().manual_seed(0))
    assert pb.patch_frame.shape == (48,) and pb.edge_patch.shape == (48 * 3,)
    assert bool((pb.edge_dst != pb.patch_frame[pb.edge_patch]).all())
    uv, _ = reproject(pb.R0, pb.t0, clip.T_bc, clip.intrinsics, pb.patch_uv[pb.edge_patch],
                      pb.d0[pb.edge_patch], pb.patch_frame[pb.edge_patch], pb.edge_dst)
    torch.testing.assert_close(uv, pb.gt_uv)
    assert float(pb.gt_valid.float().mean()) > 0.5
    noisy = build_problem(clip, score, 12, TrainSettings(), torch.Generator().manual_seed(0))
    torch.testing.assert_close(noisy.R0[0], clip.R_wb[0])  # the gauge frame stays exact


@pytest.mark.slow
@pytest.mark.parametrize("use_ba", [False, True])
def test_few_steps_reduce_the_error_on_one_clip(data: Path, use_ba: bool) -> None:
    torch.manual_seed(0)
    net = FrontendNet(TINY)
    big = Perturbation(3.0, 0.15, 0.5)
    obj = PretrainObjective(net, TrainSettings(n_updates=2, use_ba=use_ba, perturbation=big))
    clip = ClipDataset(find_sequences(data), 3, 1, crop=(128, 64), augment=False)[0]
    opt = torch.optim.AdamW(net.parameters(), lr=2e-3)
    first = last = None
    for _ in range(20):
        loss, m = obj(clip, torch.Generator().manual_seed(5))
        opt.zero_grad()
        loss.backward()
        opt.step()
        first = m if first is None else first
        last = m
    assert first["epe_init"] > 3.0
    assert last["epe_pred"] < 0.8 * first["epe_pred"]
    assert last["epe_init"] == pytest.approx(first["epe_init"])
    if use_ba:
        assert "rot_err_deg" in last


@pytest.mark.slow
def test_resume_continues_from_the_checkpoint(data: Path, tmp_path: Path) -> None:
    cfg = dict(data=(str(data),), out=str(tmp_path / "run"), preset="cpu", clip_len=3,
               crop=(128, 64), checkpoint_every=1, settings=TrainSettings(n_updates=1))
    run_pretraining(PretrainConfig(steps=2, **cfg))
    prog = json.loads((tmp_path / "run" / "progress.json").read_text())
    assert prog["steps"] == 2 and prog["final"]
    run_pretraining(PretrainConfig(steps=3, **cfg))
    prog = json.loads((tmp_path / "run" / "progress.json").read_text())
    assert prog["steps"] == 3
    assert (tmp_path / "run" / "frontend_latest.safetensors").is_file()
    assert any((tmp_path / "run" / "tb").iterdir())
    # a new run initialised from those weights starts its own schedule at step 0
    latest = tmp_path / "run" / "frontend_latest.safetensors"
    run_pretraining(PretrainConfig(steps=1, **{**cfg, "out": str(tmp_path / "ft")},
                                   init_weights=str(latest)))
    prog = json.loads((tmp_path / "ft" / "progress.json").read_text())
    assert prog["steps"] == 1 and prog["init_weights"] == latest.name  # outside the repo: the name
    # ... and its weights carry the lineage: the 3 earlier steps, then its own 1
    meta = read_metadata(tmp_path / "ft" / "frontend_latest.safetensors")
    assert [ph["name"] for ph in meta["phases"]] == ["phase1", "phase2"]
    assert [ph["steps"] for ph in meta["phases"]] == [3, 1]
    assert meta["total_steps"] == 4 and meta["phase_name"] == "phase2"
    assert meta["total_wall_seconds"] == pytest.approx(
        sum(ph["wall_seconds"] for ph in meta["phases"]), abs=0.11)


def test_phase_lineage_chains_earlier_phases() -> None:
    """A file without ``phases`` counts as one phase; totals sum every phase."""
    old = {"steps": 10, "wall_seconds": 5.0, "final": True, "config": {}, "format": "x"}
    first = phase_lineage({"steps": 4, "wall_seconds": 2.5, "final": False,
                           "stopped_by": "max_minutes (1) at step 4 of 9 planned"}, "ft", old)
    assert [ph["name"] for ph in first["phases"]] == ["phase 1", "ft"]
    assert "config" not in first["phases"][0] and first["phases"][1]["stopped_by"]
    assert (first["total_steps"], first["total_wall_seconds"]) == (14, 7.5)
    second = phase_lineage({"steps": 1, "wall_seconds": 1.0}, "again", {**old, **first})
    assert [ph["name"] for ph in second["phases"]] == ["phase 1", "ft", "again"]
    assert second["total_steps"] == 15
    fresh = phase_lineage({"steps": 3, "wall_seconds": 1.0}, "phase1")
    assert fresh["total_steps"] == 3 and len(fresh["phases"]) == 1
    # names continue the highest number (the shipped file skips an unshipped phase 4)
    assert next_phase_name(None) == "phase1" and next_phase_name(old) == "phase2"
    skip = {"phases": [{"name": "phase3 (init from phase2)"}, {"name": "phase5"}, {"name": "x"}]}
    assert next_phase_name(skip) == "phase6"


@pytest.mark.slow
def test_torchrun_two_gloo_processes(data: Path, tmp_path: Path) -> None:
    out = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2",
           "--master_port", str(29500 + os.getpid() % 1000),
           str(REPO / "scripts" / "pretrain.py"), "--data", str(data), "--out", str(out),
           "--steps", "2", "--clip-len", "3", "--crop", "128", "64", "--updates", "1",
           "--checkpoint-every", "1", "--no-resume"]
    res = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    prog = json.loads((out / "progress.json").read_text())
    assert prog["world_size"] == 2 and prog["steps"] == 2


def test_cli_passes_the_scale_augmentation() -> None:
    """``--scale-aug P S_MIN`` reaches the config; without it clips keep their size."""
    cli = load_script("pretrain")
    threads = torch.get_num_threads()
    try:
        base = ["--data", "d", "--out", "o"]
        assert cli.parse_args(base).scale is None
        assert cli.parse_args([*base, "--scale-aug", "0.5", "0.47"]).scale == (0.5, 0.47)
        assert cli.parse_args(base).phase_name is None
        assert cli.parse_args([*base, "--phase-name", "phase8"]).phase_name == "phase8"
    finally:
        torch.set_num_threads(threads)
