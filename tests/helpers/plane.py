"""A tiny rendered sequence in the synthetic ASL layout: a textured plane seen by a moving camera,
with exact depth and poses (the front-end and pre-training tests read it)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

K_TEST = np.array([120.0, 120.0, 79.5, 47.5])
PLANE_Z = 3.0  # world plane z = 3 m, seen by a camera looking along +z


def _texture(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = rng.random((24, 24)).astype(np.float32)
    t = cv2.resize(t, (512, 512), interpolation=cv2.INTER_CUBIC)
    return cv2.GaussianBlur(t, (0, 0), 4.0) * 2.0 - 0.5


def write_plane_sequence(root: Path, n_frames: int = 8, seed: int = 0, width: int = 160,
                         height: int = 96) -> Path:
    """Render a textured plane (world z = 3) seen by a moving camera; write the ASL layout."""
    rng = np.random.default_rng(seed)
    tex = _texture(seed)
    mav0 = root / "mav0"
    for d in ("cam0/data", "depth0/data", "state_groundtruth_estimate0"):
        (mav0 / d).mkdir(parents=True, exist_ok=True)
    T_bc = np.eye(4)
    T_bc[:3, 3] = [0.02, -0.01, 0.0]
    fx, fy, cx, cy = K_TEST
    yaml = (f"sensor_type: camera\nT_BS:\n  cols: 4\n  rows: 4\n  data: {T_bc.ravel().tolist()}\n"
            f"rate_hz: 20\nresolution: [{width}, {height}]\ncamera_model: pinhole\n"
            f"intrinsics: [{fx}, {fy}, {cx}, {cy}]\ndistortion_model: radial-tangential\n"
            "distortion_coefficients: [0.0, 0.0, 0.0, 0.0]\n")
    (mav0 / "cam0" / "sensor.yaml").write_text(yaml)
    t0 = 1_000_000_000
    t_gt = t0 + np.arange(0, (n_frames + 1) * 10) * 5_000_000  # 200 Hz
    s = (t_gt - t0) * 1e-9
    pos = np.stack([1.5 * s + 0.02 * np.sin(7 * s + seed), 0.3 * np.sin(3 * s), 0.5 * s], -1)
    rv = np.stack([0.05 * np.sin(2 * s), 0.04 * np.cos(3 * s) - 0.04, 0.6 * s], -1)
    quat = Rotation.from_rotvec(rv).as_quat()[:, [3, 0, 1, 2]]
    rows = np.concatenate([t_gt[:, None], pos, quat, np.zeros((len(s), 9))], 1)
    with open(mav0 / "state_groundtruth_estimate0" / "data.csv", "w") as fh:
        fh.write("#timestamp,p_x,p_y,p_z,q_w,q_x,q_y,q_z,v_x,v_y,v_z,bw_x,bw_y,bw_z,ba_x,ba_y,ba_z\n")
        for r in rows:
            fh.write(f"{int(r[0])}," + ",".join(f"{x:.12f}" for x in r[1:]) + "\n")
    uu, vv = np.meshgrid(np.arange(width), np.arange(height))
    rays = np.stack([(uu - cx) / fx, (vv - cy) / fy, np.ones_like(uu, float)], -1)
    lines = []
    for k in range(n_frames):
        i = 10 * k + int(rng.integers(0, 3))
        R_wb = Rotation.from_rotvec(rv[i]).as_matrix()
        R_wc, t_wc = R_wb @ T_bc[:3, :3], R_wb @ T_bc[:3, 3] + pos[i]
        r_w = rays @ R_wc.T
        lam = (PLANE_Z - t_wc[2]) / r_w[..., 2]
        X = t_wc + lam[..., None] * r_w
        mx = (X[..., 0] * 100 + 256).astype(np.float32)
        my = (X[..., 1] * 100 + 256).astype(np.float32)
        img = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        img8 = np.clip(img * 255, 0, 255).astype(np.uint8)
        depth_mm = np.clip(lam * 1000.0 + 0.5, 0, 65535).astype(np.uint16)  # ray z = 1
        name = f"{t_gt[i]}.png"
        cv2.imwrite(str(mav0 / "cam0" / "data" / name), img8)
        cv2.imwrite(str(mav0 / "depth0" / "data" / name), depth_mm)
        lines.append(f"{t_gt[i]},{name}\n")
    (mav0 / "cam0" / "data.csv").write_text("#timestamp [ns],filename\n" + "".join(lines))
    return root
