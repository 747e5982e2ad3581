"""The sliding window: the one data structure both back ends (GTSAM and torch) read.

Keyframe states (T_wb, v_w, b_a, b_g), patches anchored in their source keyframe with one inverse
depth each, edges (patch -> target keyframe) with the target pixel p_hat and the 2-value weight
from the predicted confidence, raw IMU samples of each interval between consecutive keyframes
(kept raw so that dropping a keyframe re-preintegrates the merged interval), the predicted
biases, the IMU noise and bias-prior sigmas (``ImuConfig``), the camera, and an optional
Gaussian prior left by marginalisation.
Saved as ``.npz`` (atomic write); loading a bad file raises ``DataError`` naming the file.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from avio.data.types import ImuNoise
from avio.errors import ArgumentError, ConfigError, DataError
from avio.io_utils import atomic_path

STATE_DIM = 15  # per keyframe: [rot 3, trans 3] (Pose3 tangent), vel 3, bias [acc 3, gyro 3]
FORMAT_VERSION = 1


@dataclass
class MarginalPrior:
    """Gaussian prior 0.5 |A delta - b|^2 left by marginalisation, on the states of ``frames``.

    ``delta`` stacks, per frame in ``frames`` order, the local coordinates (STATE_DIM each:
    Pose3.localCoordinates, then vector differences of v, b_a, b_g) of the current state from the
    linearisation point (R_lin, t_lin, v_lin, ba_lin, bg_lin), as GTSAM's LinearContainerFactor.
    """

    frames: np.ndarray  # (M,) int64, keyframe indices in the window
    A: np.ndarray  # (rows, M * STATE_DIM)
    b: np.ndarray  # (rows,)
    R_lin: np.ndarray  # (M, 3, 3)
    t_lin: np.ndarray  # (M, 3)
    v_lin: np.ndarray  # (M, 3)
    ba_lin: np.ndarray  # (M, 3)
    bg_lin: np.ndarray  # (M, 3)


@dataclass
class ImuConfig:
    """The window's IMU noise model (densities, integration noise, gravity) and bias prior."""

    noise: ImuNoise = field(default_factory=ImuNoise)
    bias_prior_sigma_acc: float = 0.02  # hand-set sigma of the learned-bias prior (Eq. 11-12)
    bias_prior_sigma_gyro: float = 0.002


# The ``imu_config`` array of a saved window, in this order. Files written before ImuConfig held
# an ImuNoise store the first 8 values (no rate_hz) and load with the default rate.
_IMU_CONFIG_NOISE = ("acc_noise_density", "gyro_noise_density", "acc_random_walk",
                     "gyro_random_walk", "integration_sigma", "gravity")
_IMU_CONFIG_LAYOUT = _IMU_CONFIG_NOISE + ("bias_prior_sigma_acc", "bias_prior_sigma_gyro",
                                          "rate_hz")


def _imu_config_array(cfg: ImuConfig) -> np.ndarray:
    vals = [getattr(cfg.noise, n) for n in _IMU_CONFIG_NOISE]
    vals += [cfg.bias_prior_sigma_acc, cfg.bias_prior_sigma_gyro, cfg.noise.rate_hz]
    return np.array(vals, dtype=np.float64)


def _imu_config_from_array(vals: np.ndarray, path: Path) -> ImuConfig:
    n = len(_IMU_CONFIG_LAYOUT)
    if vals.shape not in ((n,), (n - 1,)):
        raise DataError(path, "imu_config has the wrong length")
    named = dict(zip(_IMU_CONFIG_LAYOUT, vals.tolist(), strict=False))  # old files: no rate_hz
    try:
        noise = ImuNoise(**{k: named[k] for k in _IMU_CONFIG_NOISE + ("rate_hz",) if k in named})
    except ConfigError as exc:
        raise DataError(path, f"bad imu_config ({exc})") from None
    return ImuConfig(noise=noise, bias_prior_sigma_acc=named["bias_prior_sigma_acc"],
                     bias_prior_sigma_gyro=named["bias_prior_sigma_gyro"])


@dataclass
class Window:
    """Up to 10 keyframes with their patches, edges, IMU intervals and marginalisation prior."""

    t_ns: np.ndarray  # (K,) int64 keyframe times
    R_wb: np.ndarray  # (K, 3, 3)
    t_wb: np.ndarray  # (K, 3)
    v_w: np.ndarray  # (K, 3)
    bias_acc: np.ndarray  # (K, 3) current bias estimates
    bias_gyro: np.ndarray  # (K, 3)
    inv_depth: np.ndarray  # (P,)
    patch_uv: np.ndarray  # (P, 2) patch centre in its source keyframe
    patch_frame: np.ndarray  # (P,) int64
    edge_patch: np.ndarray  # (E,) int64
    edge_dst: np.ndarray  # (E,) int64
    target_uv: np.ndarray  # (E, 2) p_hat = initial reprojection + predicted delta
    weight: np.ndarray  # (E, 2) confidence-derived weights >= 0
    intrinsics: np.ndarray  # (4,) fx fy cx cy
    image_size: np.ndarray  # (2,) width height
    T_bc: np.ndarray  # (4, 4)
    imu_acc: np.ndarray  # (K-1, N, 3) raw accelerometer samples of interval k -> k+1
    imu_gyro: np.ndarray  # (K-1, N, 3)
    imu_dt: np.ndarray  # (K-1, N) sample durations (s); padded entries have mask False
    imu_mask: np.ndarray  # (K-1, N) bool
    bias_pred_acc: np.ndarray  # (K, 3) predicted bias b_hat (preintegration and bias prior)
    bias_pred_gyro: np.ndarray  # (K, 3)
    imu: ImuConfig = field(default_factory=ImuConfig)
    prior: MarginalPrior | None = None
    # (K,) bool: keyframes detected standing still, held to zero velocity (IMU modes); None: none
    zero_velocity: np.ndarray | None = None

    @property
    def n_frames(self) -> int:
        """Number of keyframes K."""
        return int(self.t_wb.shape[0])

    @property
    def n_patches(self) -> int:
        """Number of patches P."""
        return int(self.inv_depth.shape[0])

    @property
    def n_edges(self) -> int:
        """Number of edges E."""
        return int(self.edge_patch.shape[0])

    def validate(self, path: str | Path = "<window>") -> None:
        """Raise DataError when shapes or indices are inconsistent."""
        K, P, E = self.n_frames, self.n_patches, self.n_edges
        want = {
            "t_ns": (K,), "R_wb": (K, 3, 3), "t_wb": (K, 3), "v_w": (K, 3),
            "bias_acc": (K, 3), "bias_gyro": (K, 3), "patch_uv": (P, 2), "patch_frame": (P,),
            "edge_dst": (E,), "target_uv": (E, 2), "weight": (E, 2), "intrinsics": (4,),
            "image_size": (2,), "T_bc": (4, 4), "bias_pred_acc": (K, 3),
            "bias_pred_gyro": (K, 3),
        }
        for name, shape in want.items():
            got = tuple(getattr(self, name).shape)
            if got != shape:
                raise DataError(path, f"field {name} has shape {got}, expected {shape}")
        n_int = max(K - 1, 0)
        if self.imu_acc.ndim != 3 or self.imu_acc.shape[0] != n_int:
            raise DataError(path, f"imu_acc must be ({n_int}, N, 3), got {self.imu_acc.shape}")
        N = self.imu_acc.shape[1]
        for name, shape in {"imu_gyro": (n_int, N, 3), "imu_dt": (n_int, N),
                            "imu_mask": (n_int, N)}.items():
            if tuple(getattr(self, name).shape) != shape:
                raise DataError(path, f"field {name} must have shape {shape}")
        if P and (self.patch_frame.min() < 0 or self.patch_frame.max() >= K):
            raise DataError(path, "patch_frame index out of range")
        if E and (self.edge_patch.min() < 0 or self.edge_patch.max() >= P):
            raise DataError(path, "edge_patch index out of range")
        if E and (self.edge_dst.min() < 0 or self.edge_dst.max() >= K):
            raise DataError(path, "edge_dst index out of range")
        if E and (self.weight < 0).any():
            raise DataError(path, "negative edge weights")
        if self.zero_velocity is not None and self.zero_velocity.shape != (K,):
            raise DataError(path, f"zero_velocity must have shape ({K},)")
        if self.prior is not None:
            M = self.prior.frames.shape[0]
            A, b = self.prior.A, self.prior.b
            if A.shape[1] != M * STATE_DIM or A.shape[0] != b.shape[0]:
                raise DataError(path, "marginal prior A/b shapes do not match its frames")
            if M and (self.prior.frames.min() < 0 or self.prior.frames.max() >= K):
                raise DataError(path, "marginal prior frame index out of range")

    def copy(self) -> Window:
        """Deep copy (arrays copied) so that solvers can update states without aliasing."""
        kw = {f.name: np.array(getattr(self, f.name), copy=True)
              for f in fields(self) if f.name not in ("imu", "prior", "zero_velocity")}
        prior = None if self.prior is None else MarginalPrior(
            **{f.name: np.array(getattr(self.prior, f.name), copy=True)
               for f in fields(MarginalPrior)})
        zv = None if self.zero_velocity is None else np.array(self.zero_velocity, dtype=bool)
        return Window(**kw, imu=replace(self.imu), prior=prior, zero_velocity=zv)

    def with_states(self, R_wb: np.ndarray, t_wb: np.ndarray, v_w: np.ndarray,
                    bias_acc: np.ndarray, bias_gyro: np.ndarray, inv_depth: np.ndarray
                    ) -> Window:
        """A copy of the window with new states (e.g. the solution of a solver)."""
        w = self.copy()
        w.R_wb, w.t_wb, w.v_w = np.array(R_wb), np.array(t_wb), np.array(v_w)
        w.bias_acc, w.bias_gyro = np.array(bias_acc), np.array(bias_gyro)
        w.inv_depth = np.array(inv_depth)
        return w


_FLOAT_FIELDS = [f.name for f in fields(Window)
                 if f.name not in ("imu", "prior", "zero_velocity")]
_INT_FIELDS = {"t_ns", "patch_frame", "edge_patch", "edge_dst"}


def save_window(window: Window, path: str | Path) -> None:
    """Write the window to ``path`` (.npz) atomically (temp file in the same folder + replace)."""
    path = Path(path)
    window.validate(path)
    arrays: dict[str, np.ndarray] = {name: getattr(window, name) for name in _FLOAT_FIELDS}
    arrays["format_version"] = np.array(FORMAT_VERSION)
    arrays["imu_config"] = _imu_config_array(window.imu)
    if window.prior is not None:
        for f in fields(MarginalPrior):
            arrays[f"prior_{f.name}"] = getattr(window.prior, f.name)
    if window.zero_velocity is not None:
        arrays["zero_velocity"] = np.asarray(window.zero_velocity, dtype=bool)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)


def load_window(path: str | Path) -> Window:
    """Read a window written by ``save_window``; DataError on a missing, corrupt or bad file."""
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "window file does not exist")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise DataError(path, f"not a readable window .npz ({exc})") from exc
    version = int(data.get("format_version", -1))
    if version != FORMAT_VERSION:
        raise DataError(path, f"window format version {version}, expected {FORMAT_VERSION}")
    missing = [n for n in _FLOAT_FIELDS + ["imu_config"] if n not in data]
    if missing:
        raise DataError(path, f"window file lacks fields {missing}")
    kw = {}
    for name in _FLOAT_FIELDS:
        arr = data[name]
        if name in _INT_FIELDS:
            kw[name] = arr.astype(np.int64)
        elif name == "imu_mask":
            kw[name] = arr.astype(bool)
        else:
            kw[name] = arr.astype(np.float64)
    imu = _imu_config_from_array(data["imu_config"], path)
    prior = None
    if "prior_A" in data:
        try:
            prior = MarginalPrior(**{f.name: data[f"prior_{f.name}"]
                                     for f in fields(MarginalPrior)})
        except KeyError as exc:
            raise DataError(path, f"incomplete marginal prior ({exc})") from exc
        prior.frames = prior.frames.astype(np.int64)
    zv = data["zero_velocity"].astype(bool) if "zero_velocity" in data else None
    window = Window(**kw, imu=imu, prior=prior, zero_velocity=zv)
    window.validate(path)
    return window


def merge_out_keyframe(window: Window, k: int) -> Window:
    """The window without inner keyframe k (0 < k < K-1): its patches and the edges into it are
    dropped (as DPVO removes a frame) and IMU intervals k-1 and k are merged from their raw
    samples, so that both solvers re-preintegrate the merged interval at the predicted bias of
    keyframe k-1."""
    K = window.n_frames
    if not 0 < k < K - 1:
        raise ArgumentError(f"only an inner keyframe can be merged out, got {k} of {K}")
    keep_f = np.arange(K) != k
    new_frame = np.cumsum(keep_f) - 1
    keep_p = window.patch_frame != k
    new_patch = np.cumsum(keep_p) - 1
    keep_e = keep_p[window.edge_patch] & (window.edge_dst != k)
    # Concatenate the valid samples of intervals k-1 and k, pad to a common length.
    def merged(a: np.ndarray, mask: np.ndarray) -> np.ndarray:
        return np.concatenate([a[k - 1][mask[k - 1]], a[k][mask[k]]])

    m = window.imu_mask
    n_new = int(m[k - 1].sum() + m[k].sum())
    intervals = [i for i in range(K - 1) if i not in (k - 1, k)]
    N = max(n_new, window.imu_acc.shape[1])
    acc = np.zeros((K - 2, N, 3))
    gyro = np.zeros((K - 2, N, 3))
    dt = np.ones((K - 2, N))
    mask = np.zeros((K - 2, N), dtype=bool)
    order = sorted(intervals + [k - 1])
    for row, i in enumerate(order):
        if i == k - 1:
            a, g, d = (merged(x, m) for x in (window.imu_acc, window.imu_gyro, window.imu_dt))
        else:
            a, g, d = (x[i][m[i]] for x in (window.imu_acc, window.imu_gyro, window.imu_dt))
        n = a.shape[0]
        acc[row, :n], gyro[row, :n], dt[row, :n], mask[row, :n] = a, g, d, True
    w = window.copy()
    out = Window(
        t_ns=w.t_ns[keep_f], R_wb=w.R_wb[keep_f], t_wb=w.t_wb[keep_f], v_w=w.v_w[keep_f],
        bias_acc=w.bias_acc[keep_f], bias_gyro=w.bias_gyro[keep_f],
        inv_depth=w.inv_depth[keep_p], patch_uv=w.patch_uv[keep_p],
        patch_frame=new_frame[w.patch_frame[keep_p]],
        edge_patch=new_patch[w.edge_patch[keep_e]], edge_dst=new_frame[w.edge_dst[keep_e]],
        target_uv=w.target_uv[keep_e], weight=w.weight[keep_e], intrinsics=w.intrinsics,
        image_size=w.image_size, T_bc=w.T_bc, imu_acc=acc, imu_gyro=gyro, imu_dt=dt,
        imu_mask=mask, bias_pred_acc=w.bias_pred_acc[keep_f],
        bias_pred_gyro=w.bias_pred_gyro[keep_f], imu=w.imu, prior=None,
        zero_velocity=None if w.zero_velocity is None else w.zero_velocity[keep_f])
    if window.prior is not None:
        if k in set(window.prior.frames.tolist()):
            raise ArgumentError("cannot merge out a keyframe that the marginalisation prior holds")
        out.prior = MarginalPrior(**{f.name: np.array(getattr(window.prior, f.name))
                                     for f in fields(MarginalPrior)})
        out.prior.frames = new_frame[window.prior.frames]
    out.validate()
    return out
