"""Classic systems run beside avio as benchmark peers: today OpenVINS (monocular, GPL-3.0).

The project links and copies nothing of a peer: it only calls its built binary, the ROS-free
``asl_driver <asl_root> <estimator_config.yaml> <out.tum> [--det]`` of
``shared/peers/rebuild_openvins.sh``, which writes the IMU pose of every image it processes
after its initialisation as TUM lines and prints ``RESULT`` / ``fps=`` lines. The driver's
config folder (``config_euroc_mono/`` beside the binary: OpenVINS's EuRoC config made
monocular) is copied per run with its two Kalibr files rewritten from the sequence's own
calibration (:func:`write_openvins_config`), so that a synthetic camera is not run with
EuRoC's intrinsics.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from avio.config_io import portable_path
from avio.data.calibration import CameraCalibration
from avio.data.types import ImuNoise
from avio.errors import ConfigError, EvaluationError
from avio.eval.trajectory import Trajectory, read_tum

OPENVINS_ENV = "AVIO_PEER_OPENVINS"
OPENVINS_CONFIG = "config_euroc_mono"  # beside the binary, as rebuild_openvins.sh leaves it
ESTIMATOR_YAML = "estimator_config.yaml"
IMUCAM_YAML = "kalibr_imucam_chain.yaml"
IMU_YAML = "kalibr_imu_chain.yaml"
_HOW = "--peer-openvins PATH or $AVIO_PEER_OPENVINS; build it with shared/peers/rebuild_openvins.sh"


def find_openvins(given: str | None = None) -> tuple[Path | None, str | None]:
    """The OpenVINS driver (``given``, else ``$AVIO_PEER_OPENVINS``) and None, or None and the
    note saying why the openvins row is skipped."""
    where = given or os.environ.get(OPENVINS_ENV)
    if not where:
        return None, f"openvins skipped: no peer binary given ({_HOW})"
    path = Path(where).expanduser()
    shown = portable_path(path, outside="name")
    if not path.is_file() or not os.access(path, os.X_OK):
        return None, f"openvins skipped: {shown} is not an executable file ({_HOW})"
    if not (openvins_config_dir(path) / ESTIMATOR_YAML).is_file():
        return None, (f"openvins skipped: no {OPENVINS_CONFIG}/{ESTIMATOR_YAML} beside {shown} "
                      "(rebuild_openvins.sh writes it there)")
    return path, None


def openvins_config_dir(binary: Path) -> Path:
    """The driver's config folder: ``config_euroc_mono/`` beside it."""
    return Path(binary).parent / OPENVINS_CONFIG


def peer_identity(binary: str | Path) -> dict:
    """What names the peer's result without a machine's path: the binary's name, the OpenVINS
    revision it was built from (``openvins_rev.txt`` beside it) and its config's digest."""
    binary = Path(binary)
    rev = binary.parent / "openvins_rev.txt"
    cfg = openvins_config_dir(binary) / ESTIMATOR_YAML
    return {"binary": binary.name,
            "revision": rev.read_text().strip()[:12] if rev.is_file() else None,
            "config_sha1": hashlib.sha1(cfg.read_bytes()).hexdigest()[:12]
            if cfg.is_file() else None}


# --------------------------------------------------------------------------- the config


def _num(x: float) -> str:
    """A float as the shortest text that reads back exactly (OpenCV's YAML parses it)."""
    return repr(float(x))


def _flow(values: object) -> str:
    return "[" + ", ".join(_num(v) for v in np.asarray(values, dtype=float).ravel()) + "]"


def imucam_yaml(calib: CameraCalibration, T_bc: np.ndarray) -> str:
    """OpenVINS's ``kalibr_imucam_chain.yaml`` of one camera: T_imu_cam (camera to IMU, the
    sequence's T_bc), the raw intrinsics, distortion model and coefficients, resolution."""
    rows = "\n".join(f"    - {_flow(r)}" for r in np.asarray(T_bc, dtype=float))
    return ("%YAML:1.0\n\n"
            "# written by avio.eval.peers from the sequence's own calibration\n"
            "cam0:\n"
            "  T_imu_cam: # rotation from camera to IMU R_CtoI, position of camera in IMU p_CinI\n"
            f"{rows}\n"
            "  camera_model: pinhole\n"
            f"  distortion_coeffs: {_flow(calib.distortion)}\n"
            f"  distortion_model: {calib.distortion_model}\n"
            f"  intrinsics: {_flow([calib.fx, calib.fy, calib.cx, calib.cy])} #fu, fv, cu, cv\n"
            f"  resolution: [{int(calib.width)}, {int(calib.height)}]\n"
            "  rostopic: /cam0/image_raw\n")


def _set_keys(path: Path, values: dict[str, float]) -> None:
    """Rewrite ``key: value`` lines of an OpenVINS YAML in place (comments kept); ConfigError
    for a key the file lacks."""
    text = path.read_text()
    for key, value in values.items():
        pattern = re.compile(rf"^(\s*{re.escape(key)}:[ \t]*)[^#\n]*?([ \t]*(#.*)?)$", re.M)
        text, n = pattern.subn(lambda m, v=value: f"{m.group(1)}{_num(v)}{m.group(2)}", text,
                               count=1)
        if n == 0:
            raise ConfigError(f"{path.name} of the OpenVINS config has no {key!r} key")
    path.write_text(text)


def write_openvins_config(src: Path, dst: Path, calib: CameraCalibration, T_bc: np.ndarray,
                          noise: ImuNoise | None) -> Path:
    """Copy the peer's config folder ``src`` to ``dst`` with the sequence's camera/IMU
    calibration written in (EuRoC's IMU noise kept when the sequence has no IMU sensor.yaml);
    returns the copied ``estimator_config.yaml``."""
    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(src, dst)
    (dst / IMUCAM_YAML).write_text(imucam_yaml(calib, T_bc))
    if noise is not None:
        _set_keys(dst / IMU_YAML, {
            "accelerometer_noise_density": noise.acc_noise_density,
            "accelerometer_random_walk": noise.acc_random_walk,
            "gyroscope_noise_density": noise.gyro_noise_density,
            "gyroscope_random_walk": noise.gyro_random_walk,
            "update_rate": noise.rate_hz})
        _set_keys(dst / ESTIMATOR_YAML, {"gravity_mag": noise.gravity})
    return dst / ESTIMATOR_YAML


def asl_prefix(root: Path, dst: Path, max_frames: int) -> Path:
    """An ASL folder at ``dst`` showing the first ``max_frames`` images of ``root`` (links to
    its files, a shortened ``cam0/data.csv``), for a run cut like avio's ``--max-frames``."""
    src = Path(root).resolve() / "mav0"
    mav0 = dst / "mav0"
    if dst.exists():
        shutil.rmtree(dst)
    (mav0 / "cam0").mkdir(parents=True)
    for entry in src.iterdir():
        if entry.name != "cam0":
            (mav0 / entry.name).symlink_to(entry)
    for entry in (src / "cam0").iterdir():
        if entry.name != "data.csv":
            (mav0 / "cam0" / entry.name).symlink_to(entry)
    lines = (src / "cam0" / "data.csv").read_text().splitlines()
    head = [ln for ln in lines if ln.startswith("#") or not ln.strip()][:1]
    rows = [ln for ln in lines if ln.strip() and not ln.startswith("#")][:max_frames]
    (mav0 / "cam0" / "data.csv").write_text("\n".join(head + rows) + "\n")
    return dst


# --------------------------------------------------------------------------- one run


@dataclass(frozen=True)
class PeerRun:
    """What one driver run gave: its poses and what it printed about itself."""

    trajectory: Trajectory
    fps: float  # images fed per second of the driver's own wall time
    wall_s: float | None
    frames: int | None  # images fed to the estimator
    init_after_s: float | None  # first posed image, seconds after the first image
    peak_rss_mb: float | None  # the driver process's own peak
    log: Path
    config: Path


def _parse(pattern: str, text: str, cast: type = float) -> float | int | None:
    m = re.search(pattern, text)
    return None if m is None else cast(m.group(1))


def _tail(text: str, n: int = 3) -> str:
    """The last ``n`` lines of the output, one line, without terminal colour codes."""
    lines = [ln.strip() for ln in re.sub(r"\x1b\[[0-9;]*m", "", text).splitlines() if ln.strip()]
    return " | ".join(lines[-n:]) if lines else "no output"


# Forks the command from a bare interpreter and writes "<peak RSS kB> <exit code>" to argv[1]:
# Linux counts a child's peak RSS from its fork, so forked from the (large) trial process the
# driver would report that process's memory as its own.
_LAUNCHER = """import os, sys
pid = os.fork()
if pid == 0:
    try:
        os.execv(sys.argv[2], sys.argv[2:])
    except OSError as exc:
        print(f"cannot run {sys.argv[2]}: {exc}", file=sys.stderr, flush=True)
    os._exit(127)
_, status, usage = os.wait4(pid, 0)
with open(sys.argv[1], "w") as f:
    f.write(f"{usage.ru_maxrss} {os.waitstatus_to_exitcode(status)}")
"""


def run_driver(argv: list[str], log: Path, timeout_s: float) -> tuple[int, float | None, str]:
    """Run ``argv`` with its output in ``log``: (exit status, negative for a signal; its own
    peak RSS in MB, None if unknown; the output), killed after ``timeout_s``."""
    usage = log.with_suffix(".rusage")
    usage.unlink(missing_ok=True)
    with open(log, "wb") as f:
        proc = subprocess.Popen([sys.executable, "-I", "-S", "-c", _LAUNCHER, str(usage), *argv],
                                stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True)
        try:
            rc = proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)  # the launcher and the driver
            proc.wait()
            return -signal.SIGKILL, None, log.read_text(errors="replace")
    text = log.read_text(errors="replace")
    if not usage.is_file():
        return rc, None, text
    kb, rc = (int(x) for x in usage.read_text().split())
    return rc, kb / 1024, text


def run_openvins(binary: Path, root: Path, calib: CameraCalibration, T_bc: np.ndarray,
                 noise: ImuNoise | None, work: Path, max_frames: int | None = None,
                 timeout_s: float = 3600.0) -> PeerRun:
    """Run the OpenVINS driver on the ASL folder ``root`` with a config written for its
    calibration, everything in ``work``; EvaluationError when it fails or poses nothing."""
    root = Path(root)
    if not (root / "mav0" / "cam0" / "data.csv").is_file():
        raise EvaluationError(f"{root.name}: openvins runs on ASL folders only "
                              "(mav0/cam0/data.csv)")
    work.mkdir(parents=True, exist_ok=True)
    config = write_openvins_config(openvins_config_dir(binary), work / "config", calib, T_bc,
                                   noise)
    if max_frames is not None:
        root = asl_prefix(root, work / "asl", max_frames)
    est, log = work / "est.tum", work / "log.txt"
    est.unlink(missing_ok=True)
    rc, rss_mb, text = run_driver([str(binary), str(root), str(config), str(est)], log,
                                  timeout_s)
    if rc != 0:
        why = (f"killed by signal {-rc}" + (f" after {timeout_s:.0f} s" if rc == -9 else "")
               if rc < 0 else f"exit status {rc}")
        raise EvaluationError(f"openvins driver failed ({why}): {_tail(text)}")
    fps = _parse(r"fps=([-+0-9.eE]+)", text)
    if fps is None:
        raise EvaluationError(f"openvins driver printed no fps= line: {_tail(text)}")
    if not est.is_file() or not est.read_text().strip():
        raise EvaluationError(f"openvins wrote no poses (never initialised?): {_tail(text)}")
    return PeerRun(read_tum(est), fps=float(fps), wall_s=_parse(r"wall=([-+0-9.eE]+)", text),
                   frames=_parse(r"\bfed=(\d+)", text, int),
                   init_after_s=_parse(r"first initialised output at t=\S+ s \(([-0-9.]+) s",
                                       text),
                   peak_rss_mb=rss_mb, log=log, config=config.parent)
