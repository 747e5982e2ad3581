"""Generate one synthetic sequence: scene, trajectory, IMU, rendered frames, ASL files."""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import os
import shutil
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from avio.data.synthetic import effects, writer
from avio.data.synthetic.imu_synth import SyntheticImu, synthesize_imu
from avio.data.synthetic.knobs import Knobs
from avio.data.synthetic.motion import random_trajectory
from avio.data.synthetic.presets import (
    CAMERA_RATE_HZ,
    EUROC_CAMERA,
    EUROC_T_BC,
    IMU_RATE_HZ,
    Preset,
    get_preset,
)
from avio.data.synthetic.render import Renderer
from avio.data.synthetic.scene import Scene, build_scene
from avio.data.synthetic.textures import build_atlas, texture_names
from avio.data.synthetic.trajectory import Trajectory, TrajectoryState
from avio.data.types import PinholeCamera
from avio.errors import ConfigError

T0_NS = 1_600_000_000_000_000_000  # first IMU timestamp
IMU_DT_NS = int(round(1e9 / IMU_RATE_HZ))
FRAME_STRIDE = int(round(IMU_RATE_HZ / CAMERA_RATE_HZ))  # IMU samples per frame
LEAD_SAMPLES = 20  # IMU before the first frame and after the last (0.1 s), as in EuRoC


@dataclass(frozen=True)
class SequencePlan:
    """Everything about a sequence except its images: scene, motion, IMU, camera poses."""

    preset: Preset
    knobs: Knobs
    seed: int
    seconds: float
    texture_names: tuple[str, ...]
    scene: Scene
    trajectory: Trajectory
    camera: PinholeCamera
    t_imu_ns: np.ndarray  # (N,)
    states: TrajectoryState  # at the IMU times
    imu: SyntheticImu
    frame_index: np.ndarray  # (F,) IMU sample of each frame
    R_wc: np.ndarray  # (F, 3, 3)
    t_wc: np.ndarray  # (F, 3)

    @property
    def t_frame_ns(self) -> np.ndarray:
        return self.t_imu_ns[self.frame_index]

    @property
    def t_frame_s(self) -> np.ndarray:
        return self.states.t[self.frame_index]


def plan_sequence(preset: str, seconds: float, seed: int, knobs: Knobs) -> SequencePlan:
    """Draw the scene, trajectory and IMU of a sequence (deterministic in the seed)."""
    pre = get_preset(preset)
    if seconds <= 0:
        raise ConfigError("seconds must be positive")
    rng = np.random.default_rng([seed, 0])
    names = texture_names(knobs.texture_set)
    scene = build_scene(knobs.scene or pre.scene, rng, len(names), knobs.contrast)
    n_frames = max(int(round(seconds * CAMERA_RATE_HZ)), 1)
    n_imu = LEAD_SAMPLES * 2 + (n_frames - 1) * FRAME_STRIDE + 1
    traj = random_trajectory(rng, pre.motion, scene.free_lo, scene.free_hi,
                             (n_imu - 1) / IMU_RATE_HZ, knobs.aggressiveness, scene.view_yaw)
    if knobs.rotation_burst_deg != 0:  # no random draws: the rest of the sequence is unchanged
        traj = dataclasses.replace(traj, burst_t0=knobs.rotation_burst_at_s,
                                   burst_s=knobs.rotation_burst_s,
                                   burst_rad=float(np.radians(knobs.rotation_burst_deg)))
    sens = pre.sensor
    bg0 = rng.standard_normal(3) * sens.gyro_bias_sigma * knobs.imu_bias
    ba0 = rng.standard_normal(3) * sens.acc_bias_sigma * knobs.imu_bias
    extra = 1 if knobs.imu_sampling == "interval" else 0  # one more state closes the last step
    ext = traj.evaluate(np.arange(n_imu + extra) / IMU_RATE_HZ)
    imu = synthesize_imu(ext, sens.noise, np.random.default_rng([seed, 2]), bg0, ba0,
                         knobs.imu_noise, knobs.imu_sampling)
    states = ext if not extra else traj.evaluate(np.arange(n_imu) / IMU_RATE_HZ)
    frame_idx = LEAD_SAMPLES + FRAME_STRIDE * np.arange(n_frames)
    R_bc, t_bc = EUROC_T_BC[:3, :3], EUROC_T_BC[:3, 3]
    R_wb, p_wb = states.R_wb[frame_idx], states.p_wb[frame_idx]
    size = (knobs.width, knobs.height)
    cam = EUROC_CAMERA if size == (752, 480) else EUROC_CAMERA.scaled(*size)
    return SequencePlan(
        preset=pre, knobs=knobs, seed=int(seed), seconds=float(seconds),
        texture_names=names, scene=scene, trajectory=traj, camera=cam,
        t_imu_ns=T0_NS + IMU_DT_NS * np.arange(n_imu, dtype=np.int64), states=states, imu=imu,
        frame_index=frame_idx, R_wc=R_wb @ R_bc, t_wc=p_wb + R_wb @ t_bc,
    )


def _write_metadata(mav: Path, plan: SequencePlan, n_frames: int) -> None:
    """Calibration files and CSVs (everything but the images) listing the first ``n_frames``
    frames."""
    for sub in ("cam0/data", "depth0/data", "imu0", "state_groundtruth_estimate0"):
        (mav / sub).mkdir(parents=True)
    cam, noise, st = plan.camera, plan.preset.sensor.noise, plan.states
    writer.write_cam_yaml(mav / "cam0" / "sensor.yaml", EUROC_T_BC, cam, CAMERA_RATE_HZ)
    writer.write_depth_yaml(mav / "depth0" / "sensor.yaml", EUROC_T_BC, cam, CAMERA_RATE_HZ)
    writer.write_imu_yaml(mav / "imu0" / "sensor.yaml", noise)
    writer.write_frame_csv(mav / "cam0" / "data.csv", plan.t_frame_ns[:n_frames])
    writer.write_frame_csv(mav / "depth0" / "data.csv", plan.t_frame_ns[:n_frames])
    writer.write_imu_csv(mav / "imu0" / "data.csv", plan.t_imu_ns, plan.imu.gyro, plan.imu.acc)
    writer.write_groundtruth_csv(mav / "state_groundtruth_estimate0" / "data.csv",
                                 plan.t_imu_ns, st.p_wb, st.R_wb, st.v_w, plan.imu.bg,
                                 plan.imu.ba)
    writer.write_config(mav / "synthetic.yaml", {
        "generator": "avio.data.synthetic", "version": 1, "preset": plan.preset.name,
        "seconds": plan.seconds, "seed": plan.seed, "scene": plan.scene.name,
        "textures": list(plan.texture_names), "knobs": plan.knobs.to_dict(),
    })


def _blur_flows(plan: SequencePlan) -> np.ndarray:
    """(F, 2) image motion of the centre pixel (at 3 m) during each frame's exposure."""
    flows = np.zeros((len(plan.frame_index), 2))
    if plan.knobs.exposure_ms <= 0:
        return flows
    half = 0.5e-3 * plan.knobs.exposure_ms
    sa, sb = plan.trajectory.evaluate(plan.t_frame_s - half), plan.trajectory.evaluate(
        plan.t_frame_s + half)
    R_bc, t_bc = EUROC_T_BC[:3, :3], EUROC_T_BC[:3, 3]
    cam = plan.camera
    for j in range(len(flows)):
        X_w = sa.R_wb[j] @ (R_bc @ np.array([0.0, 0.0, 3.0]) + t_bc) + sa.p_wb[j]
        Y = R_bc.T @ (sb.R_wb[j].T @ (X_w - sb.p_wb[j]) - t_bc)
        flows[j] = (cam.fx * Y[0] / Y[2], cam.fy * Y[1] / Y[2])
    return flows


# The render job of the current sequence (module state so that spawned workers can hold it).
_JOB: dict = {}


def _worker_init(job: dict) -> None:
    """Set up a render process (spawned, not forked: OpenCV's thread pool is not fork-safe)."""
    cv2.setNumThreads(1)  # the processes are the parallelism
    _JOB.clear()
    _JOB.update(job)


def _render_frame(j: int) -> float:
    """Render, post-process and write frame ``j`` of the current job; returns its mean grey."""
    job = _JOB
    kn: Knobs = job["knobs"]
    rend = job["renderer"].render(job["R_wc"][j], job["t_wc"][j])
    gain = effects.light_gain(job["t_frame_s"][j], kn.light_level, kn.light_change,
                              kn.light_period_s)
    kernel = effects.motion_blur_kernel(job["blur_flow"][j]) if kn.exposure_ms > 0 else None
    rng = np.random.default_rng([job["seed"], 1, j])
    img = effects.apply_effects(rend.image, rng, gain, job["vignette"], kn.blur_sigma, kernel,
                                kn.image_noise)
    name = f"{job['t_frame_ns'][j]}.png"
    job["write"](job["dir"] / "cam0" / "data" / name, img)
    job["write"](job["dir"] / "depth0" / "data" / name, writer.depth_to_png(rend.depth))
    return float(img.mean())


def _render_all(n_frames: int, workers: int, progress: bool) -> np.ndarray:
    """Render every frame of ``_JOB`` (processes, or this one with PNG-writing threads)."""
    bar = tqdm(total=n_frames, desc="render", unit="frame", disable=not progress)
    means = np.zeros(n_frames)
    if workers > 1:
        ctx = mp.get_context("spawn")
        with ctx.Pool(workers, initializer=_worker_init, initargs=(dict(_JOB),)) as pool:
            for j, m in enumerate(pool.imap(_render_frame, range(n_frames), chunksize=4)):
                means[j] = m
                bar.update(1)
    else:
        with ThreadPoolExecutor(max_workers=2) as ex:
            pending = []
            _JOB["write"] = lambda path, img: pending.append(ex.submit(writer.write_png, path,
                                                                       img))
            for j in range(n_frames):
                means[j] = _render_frame(j)
                bar.update(1)
                while len(pending) > 8:  # bounded queue; re-raises write errors
                    pending.pop(0).result()
            for f in pending:
                f.result()
    bar.close()
    return means


def generate_sequence(
    out_dir: str | Path,
    preset: str = "euroc_like",
    seconds: float = 10.0,
    seed: int = 0,
    workers: int = 1,
    overwrite: bool = False,
    progress: bool = True,
    frames: int | None = None,
    **knobs,
) -> dict:
    """Render a synthetic sequence to ``out_dir/mav0`` (ASL layout) and return a summary dict.

    ``knobs`` are the fields of :class:`Knobs`. The same preset, seconds, seed and knobs give
    identical bytes whatever ``workers`` is, and a shorter sequence is a prefix of a longer
    one. ``frames`` renders and lists only the first frames (IMU, ground truth and
    ``synthetic.yaml`` still cover ``seconds``), as in a cut copy (``avio.eval.faults``). The
    sequence is written to a temporary sibling folder and renamed when complete.
    """
    t_start = time.perf_counter()
    kn = Knobs.from_dict(knobs)
    if workers < 1:
        raise ConfigError("workers must be >= 1")
    out_dir = Path(out_dir)
    if out_dir.exists() and not overwrite:
        raise ConfigError(f"{out_dir} exists (pass overwrite=True / --overwrite)")
    plan = plan_sequence(preset, seconds, seed, kn)
    n_frames = len(plan.frame_index)
    if frames is not None:
        if not 1 <= frames <= n_frames:
            raise ConfigError(f"frames must lie in [1, {n_frames}], got {frames}")
        n_frames = frames

    tmp = out_dir.parent / f".{out_dir.name}.tmp-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    try:
        mav = tmp / "mav0"
        _write_metadata(mav, plan, n_frames)
        renderer = Renderer(plan.scene, build_atlas(plan.texture_names, kn.texture_size),
                            plan.camera)
        _JOB.clear()
        _JOB.update(
            renderer=renderer, R_wc=plan.R_wc, t_wc=plan.t_wc, seed=plan.seed, knobs=kn,
            dir=mav, t_frame_s=plan.t_frame_s, t_frame_ns=plan.t_frame_ns,
            blur_flow=_blur_flows(plan), write=writer.write_png,
            vignette=effects.vignetting_mask(plan.camera.width, plan.camera.height,
                                             kn.vignetting),
        )
        t_render, cpu_render = time.perf_counter(), time.process_time()
        means = _render_all(n_frames, workers, progress)
        render_s = time.perf_counter() - t_render
        render_cpu_s = time.process_time() - cpu_render  # this process and its threads
        if out_dir.exists():
            shutil.rmtree(out_dir)
        os.replace(tmp, out_dir)
    finally:
        _JOB.clear()
        if tmp.exists():
            shutil.rmtree(tmp)

    st = plan.states
    speed = np.linalg.norm(st.v_w, axis=1)
    return {
        "out": str(out_dir), "preset": preset, "scene": plan.scene.name, "seed": int(seed),
        "frames": int(n_frames), "imu_samples": len(plan.t_imu_ns),
        "duration_s": float(st.t[-1] - st.t[0]),
        "path_length_m": float(np.linalg.norm(np.diff(st.p_wb, axis=0), axis=1).sum()),
        "mean_speed_mps": float(speed.mean()), "max_speed_mps": float(speed.max()),
        "max_rot_rate_dps": float(np.degrees(np.linalg.norm(st.omega_b, axis=1).max())),
        "mean_intensity": float(means.mean()),
        "width": plan.camera.width, "height": plan.camera.height, "workers": int(workers),
        "render_fps": float(n_frames / max(render_s, 1e-9)),
        "render_cpu_ms_per_frame": (
            float(1e3 * render_cpu_s / n_frames) if workers == 1 else None
        ),
        "wall_s": float(time.perf_counter() - t_start),
    }
