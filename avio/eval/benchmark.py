"""Speed benchmarks of every stage, one function each, timed the same way (median wall ms).

``scripts/benchmark.py`` runs them and prints a table; nothing here is a unit test. Each
benchmark also reports process CPU ms, because the wall time depends on what else runs.
"""

from __future__ import annotations

import shutil
import statistics
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from avio.backend.problem import SolveConfig
from avio.data import open_sequence
from avio.data.synthetic import generate_sequence
from avio.data.types import ImuNoise
from avio.eval.imu_bias import time_preintegration
from avio.eval.solver_compare import compare_window
from avio.eval.synthetic_windows import PRESETS, make_synthetic_window
from avio.learning.bias_net import BiasNet
from avio.learning.correspondence import (
    bf16_correlation_available,
    correlation,
    correlation_bf16,
    feature_pyramid,
    pair_words,
)
from avio.learning.frontend_net import FrontendNet
from avio.learning.frontend_net import preset as frontend_preset
from avio.learning.imu_loss import OnlineBiasLearner
from avio.timing import sample_times
from avio.vio.run import make_frontend, run_visual_odometry


def timed(fn: Callable[[], object], repeats: int, warmup: int = 1) -> dict[str, float]:
    """Median wall and CPU milliseconds of ``fn()`` over ``repeats`` calls after a warm-up."""
    wall, cpu = sample_times(fn, repeats, warmup)
    return {"wall_ms_median": statistics.median(wall), "cpu_ms_median": statistics.median(cpu),
            "repeats": repeats}


def bench_render(seconds: float = 5.0, width: int = 752, height: int = 480) -> dict:
    """Synthetic rendering: frames/s of ``generate_sequence`` at the given size."""
    tmp = Path(tempfile.mkdtemp(prefix="avio_bench_"))
    try:
        s = generate_sequence(tmp / "seq", seconds=seconds, seed=11, width=width, height=height,
                              progress=False)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {"frames": s["frames"], "render_fps": s["render_fps"], "size": [width, height]}


def bench_preintegration(repeats: int = 20) -> dict:
    """Forward + backward preintegration of 10 intervals x 10 samples (float32)."""
    params = ImuNoise(acc_noise_density=2e-3, gyro_noise_density=1.7e-4, acc_random_walk=3e-3,
                      gyro_random_walk=2e-5)
    ms = [time_preintegration(params, repeats=1) * 1e3 for _ in range(repeats)]
    return {"fwd_bwd_ms_median": statistics.median(ms), "intervals": 10, "samples": 10}


def bench_bias_step(repeats: int = 20) -> dict:
    """One online step of the bias GRU (predict, preintegrate, IMU loss, Adam) on 1 interval."""
    torch.manual_seed(0)
    params = ImuNoise(acc_noise_density=2e-3, gyro_noise_density=1.7e-4, acc_random_walk=3e-3,
                      gyro_random_walk=2e-5)
    learner = OnlineBiasLearner(BiasNet(), params)
    n = 20
    acc = torch.randn(1, n, 3) * 0.3 + torch.tensor([0.0, 0.0, 9.81])
    gyro = torch.randn(1, n, 3) * 0.2
    dt = torch.full((1, n), 0.005)
    eye = torch.eye(3)[None]
    z = torch.zeros(1, 3)
    states = (eye, z, z, eye, z, z)
    return timed(lambda: learner.step(acc, gyro, dt, None, z, z, states), repeats)


def bench_solvers(preset: str, mode: str = "learned", windows: int = 5) -> dict:
    """GTSAM step (build + linearise + 2 GN iterations) and torch step forward/backward."""
    config = SolveConfig(mode=mode)
    res = [compare_window(make_synthetic_window(seed, PRESETS[preset]), config, torch.float64)
           for seed in range(windows)]
    w = make_synthetic_window(0, PRESETS[preset])
    return {
        "preset": preset, "mode": mode, "windows": windows,
        "keyframes": int(w.n_frames), "patches": int(w.n_patches), "edges": int(w.n_edges),
        "gtsam_step_ms_median": float(np.median([r.gtsam_ms for r in res])),
        "torch_forward_ms_median": float(np.median([r.torch_ms for r in res])),
        "torch_backward_ms_median": float(np.median([r.torch_backward_ms for r in res])),
        "max_trans_diff_m": float(max(r.trans_diff_m for r in res)),
    }


def bench_frontend(preset: str = "cpu", repeats: int = 5,
                   size: tuple[int, int] | None = None) -> dict:
    """Learned front end: encoding one frame (the preset's input or ``size`` W x H) and one
    correspondence call over a full edge set."""
    cfg = frontend_preset(preset)
    torch.manual_seed(0)
    net = FrontendNet(cfg).eval()
    w, h = size or (cfg.input_width, cfg.input_height)
    n_frames = 10
    images = torch.randint(0, 255, (n_frames, h, w), dtype=torch.uint8)
    with torch.no_grad():
        enc = timed(lambda: net.encode(images[:1]), repeats)
        feats = net.encode(images)
        P = cfg.patches_per_frame * n_frames
        patch_frame = torch.arange(n_frames).repeat_interleave(cfg.patches_per_frame)
        centers = torch.rand(P, 2) * torch.tensor([w / 4 - 8, h / 4 - 8]) + 4
        gmap, ctx = net.patch_features(feats, patch_frame, centers)
        E = min(cfg.max_edges, P * (n_frames - 1))
        edge_patch = torch.randint(0, P, (E,))
        edge_dst = (patch_frame[edge_patch] + torch.randint(1, n_frames, (E,))) % n_frames
        coords = centers[edge_patch] + torch.randn(E, 2)
        pred = timed(lambda: net.predict(feats, gmap, ctx, patch_frame, edge_patch, edge_dst,
                                         coords), repeats)
    return {"preset": preset, "input": [w, h], "edges": E,
            "encode_frame_ms_median": enc["wall_ms_median"],
            "predict_ms_median": pred["wall_ms_median"]}


def bench_tracking(frontend: str, width: int = 752, height: int = 480, frames: int = 60,
                   input_size: tuple[int, int] | None = None) -> dict:
    """Visual odometry frames/s and ms per stage on a rendered sequence (frames 40+, moving);
    ``input_size`` limits what the learned network sees (default: its weights' size)."""
    tmp = Path(tempfile.mkdtemp(prefix="avio_bench_"))
    try:
        generate_sequence(tmp / "seq", seconds=(40 + frames) / 20 + 0.2, seed=11, width=width,
                          height=height, progress=False)
        with open_sequence(tmp / "seq", start=40) as seq:
            fe = make_frontend(frontend, input_size=input_size)
            res = run_visual_odometry(seq, fe, max_frames=frames, progress=False)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    timing = {k: round(v, 2) for k, v in res["timing"].items() if k.endswith("_ms_per_frame")}
    return {"frontend": frontend, "size": [width, height],
            "network_input_size": getattr(fe, "input_size", None), "frames": res["frames"],
            "fps": res["frames"] / res["wall_s"],
            "edges_per_round": res["timing"]["mean_edges_per_round"], **timing}


def bench_correlation(edges: int = 4800, frames: int = 12, channels: int = 64,
                      size: tuple[int, int] = (94, 60), repeats: int = 20) -> dict:
    """The front end's correlation on random edges (MH_01's round: ~4,800 edges into a
    10-12 frame window of 94x60 feature maps): the float32 C++ kernel and, where the CPU has
    AVX-512 BF16, the bfloat16 one, on 1 and 2 threads."""
    g = torch.Generator().manual_seed(0)
    w, h = size
    pyr = [p.contiguous() for p in feature_pyramid(
        torch.randn(frames, channels, h, w, generator=g), 2)]
    gmap = torch.randn(480, channels, 9, generator=g)
    ep = torch.randint(0, 480, (edges,), generator=g)
    ed = torch.randint(0, frames, (edges,), generator=g)
    coords = torch.rand(edges, 2, generator=g) * torch.tensor([w - 1.0, h - 1.0])
    words, gwords = [pair_words(p, 1) for p in pyr], pair_words(gmap, 1)
    before = torch.get_num_threads()
    out: dict = {"edges": edges, "bf16_native": bf16_correlation_available()}
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            with torch.no_grad():
                out[f"float32_{threads}t"] = timed(
                    lambda: correlation(gmap, pyr, ep, ed, coords), repeats)
                if out["bf16_native"]:
                    out[f"bfloat16_{threads}t"] = timed(
                        lambda: correlation_bf16(gwords, words, ep, ed, coords), repeats)
    finally:
        torch.set_num_threads(before)
    return out


BENCHMARKS: dict[str, Callable[[], dict]] = {
    "correlation": bench_correlation,
    "render_752x480": lambda: bench_render(),
    "render_376x240": lambda: bench_render(width=376, height=240),
    "preintegration": bench_preintegration,
    "bias_predictor_step": bench_bias_step,
    "solvers_cpu_window": lambda: bench_solvers("cpu"),
    "solvers_full_window": lambda: bench_solvers("full"),
    "solvers_cpu_window_random_walk": lambda: bench_solvers("cpu", "random_walk"),
    "frontend_cpu": lambda: bench_frontend("cpu"),
    "frontend_cpu_752x480": lambda: bench_frontend("cpu", size=(752, 480)),
    "tracking_learned": lambda: bench_tracking("learned"),
    "tracking_learned_752x480": lambda: bench_tracking("learned", input_size=(752, 480)),
    "tracking_klt": lambda: bench_tracking("klt"),
}
