"""The rerun viewer: a frame listener that logs what the tracker estimates as it runs.

Entities (stable paths): ``world/camera`` (the newest tracked camera pose) with
``world/camera/image`` (its pinhole and the grey image, JPEG) and
``world/camera/image/patches`` (the matches into that image, red to green by confidence),
``world/trajectory`` (the newest pose of every tracked frame, a line strip; at the end the
final estimate of every frame), ``world/keyframes`` (the window's camera frusta),
``world/points`` (the map, :mod:`avio.vio.keyframe_map`, coloured by height; logged when it
has grown by 10 %, and at the end), ``world/groundtruth`` (static, aligned onto the estimate
at the end) and ``timings/<stage>`` (milliseconds the tracker spent per stage on the frame).
Timelines: ``camera`` (the frame's timestamp) and ``frame`` (its index). Frames the tracker
left out (barely moved) are not logged. Costs about a JPEG encoding per frame (the image is
the one the tracker read).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import rerun as rr
import torch

from avio.data.types import PinholeCamera
from avio.errors import EvaluationError
from avio.eval.metrics import Align, associate_and_align
from avio.eval.trajectory import Trajectory
from avio.geometry.projection import camera_poses
from avio.vio.keyframe_map import MapCollector
from avio.vio.visual_odometry import VisualOdometry

log = logging.getLogger(__name__)

APP_ID = "avio"
FRUSTUM_M = 0.1  # depth of the drawn keyframe frusta (metres for VIO)
# the whole map is logged again once it grew by 10 %: the recording holds ~10x the final map
# (every retirement: ~1000x; MH_01, 10k points, 45 MB against 15 MB)
MAP_GROWTH = 1.1


def recording(spawn: bool, save: str | Path | None) -> rr.RecordingStream:
    """A recording that streams to a spawned viewer and/or records to the file ``save``."""
    rec = rr.RecordingStream(APP_ID)
    if spawn and save is not None:
        rec.spawn(connect=False)
        rec.set_sinks(rr.GrpcSink(), rr.FileSink(str(save)))
    elif spawn:
        rec.spawn()
    elif save is not None:
        Path(save).parent.mkdir(parents=True, exist_ok=True)
        rec.save(str(save))
    return rec


def confidence_colors(conf: np.ndarray) -> np.ndarray:
    """RGB (N,3) uint8 from red (confidence <= 0.5) through yellow to green (1)."""
    c = np.clip((np.asarray(conf, dtype=np.float64) - 0.5) / 0.5, 0.0, 1.0)
    rgb = np.stack([np.minimum(1.0, 2.0 * (1.0 - c)), np.minimum(1.0, 2.0 * c),
                    np.zeros_like(c)], axis=1)
    return (255 * rgb).astype(np.uint8)


def height_colors(z: np.ndarray) -> np.ndarray:
    """RGB (N,3) uint8 of heights ``z`` on OpenCV's turbo map (2nd to 98th percentile)."""
    if z.size == 0:
        return np.zeros((0, 3), np.uint8)
    lo, hi = np.percentile(z, [2, 98])
    grey = (255 * np.clip((z - lo) / max(hi - lo, 1e-9), 0, 1)).astype(np.uint8)
    return cv2.applyColorMap(grey[:, None], cv2.COLORMAP_TURBO)[:, 0, ::-1].copy()


class RerunViewer:
    """Logs a tracker to a rerun recording from ``on_frame(i, tracker)``; it only reads the
    tracker (the images through ``image_of(i)``, the sequence's frame ``i``)."""

    def __init__(self, rec: rr.RecordingStream, camera: PinholeCamera, T_bc: np.ndarray,
                 image_of: Callable[[int], np.ndarray], collector: MapCollector | None = None,
                 image_every: int = 1, jpeg_quality: int = 75) -> None:
        self.rec, self.camera, self.image_of = rec, camera, image_of
        self.collector = collector
        self.image_every, self.jpeg_quality = max(1, int(image_every)), int(jpeg_quality)
        self.T_bc = torch.as_tensor(np.asarray(T_bc, dtype=np.float64))
        self.frames = 0  # tracked frames logged
        self._newest: int | None = None
        self._track: list[np.ndarray] = []
        self._seconds: dict[str, float] = {}
        self._map_n = 0
        w, h = camera.width, camera.height
        corners = np.array([[0, 0], [w, 0], [w, h], [0, h]], dtype=np.float64)
        self._rays = np.c_[(corners - [camera.cx, camera.cy]) / [camera.fx, camera.fy],
                           np.ones(4)] * FRUSTUM_M
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log("world/camera/image", rr.Pinhole(
            focal_length=[camera.fx, camera.fy], principal_point=[camera.cx, camera.cy],
            width=w, height=h, camera_xyz=rr.ViewCoordinates.RDF), static=True)

    # ------------------------------------------------------------------------------ per frame
    def on_frame(self, i: int, tracker: VisualOdometry) -> None:
        """Log frame ``i`` if the tracker tracked it (its newest window frame is new)."""
        g = tracker.graph
        if len(g) == 0 or g.frame_ids[-1] == self._newest:
            return
        rec, fid = self.rec, g.frame_ids[-1]
        self._newest = fid
        rec.set_time("frame", sequence=int(i))
        rec.set_time("camera", timestamp=np.datetime64(int(g.t_ns[-1]), "ns"))
        R_wc, t_wc = camera_poses(g.R, g.t, self.T_bc)
        R_wc, t_wc = R_wc.numpy(), t_wc.numpy()
        rec.log("world/camera", rr.Transform3D(translation=t_wc[-1], mat3x3=R_wc[-1]))
        self._track.append(g.t[-1].numpy().copy())
        rec.log("world/trajectory", rr.LineStrips3D([np.asarray(self._track)]))
        if self.frames % self.image_every == 0:
            self._log_image(i, tracker, fid)
        self._log_keyframes(R_wc, t_wc)
        self._log_timings(tracker)
        if self.collector is not None and self.collector.n_points > MAP_GROWTH * self._map_n:
            self._log_map(self.collector.points().xyz)
        self.frames += 1

    def _log_image(self, i: int, tracker: VisualOdometry, fid: int) -> None:
        last = tracker.last_image  # the frame the tracker just read, else read it again
        image = last[1] if last is not None and last[0] == fid else self.image_of(i)
        ok, jpg = cv2.imencode(".jpg", np.asarray(image),
                               [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if ok:
            self.rec.log("world/camera/image",
                         rr.EncodedImage(contents=jpg.tobytes(), media_type="image/jpeg"))
        pred = tracker.last_prediction
        if pred is None:
            return
        sel = pred.edge_dst == fid
        uv = pred.target_uv[sel].detach().numpy()
        conf = pred.confidence[sel].detach().mean(-1).numpy()
        self.rec.log("world/camera/image/patches",
                     rr.Points2D(uv, colors=confidence_colors(conf), radii=2.0))

    def _log_keyframes(self, R_wc: np.ndarray, t_wc: np.ndarray) -> None:
        """Each window frame's frustum: the image corners at FRUSTUM_M, joined to the centre."""
        far = np.einsum("fij,cj->fci", R_wc, self._rays) + t_wc[:, None]  # (F,4,3)
        rims = np.concatenate([far, far[:, :1]], axis=1)  # (F,5,3)
        spokes = np.stack([np.repeat(t_wc[:, None], 4, axis=1), far], axis=2)  # (F,4,2,3)
        strips = [*rims, *spokes.reshape(-1, 2, 3)]
        self.rec.log("world/keyframes", rr.LineStrips3D(strips, radii=0.002))

    def _log_timings(self, tracker: VisualOdometry) -> None:
        now = dict(tracker.times.seconds)
        total = 0.0
        for stage, s in now.items():
            ms = 1000.0 * (s - self._seconds.get(stage, 0.0))
            total += ms
            self.rec.log(f"timings/{stage}", rr.Scalars(ms))
        self.rec.log("timings/total", rr.Scalars(total))
        self._seconds = now

    def _log_map(self, xyz: np.ndarray) -> None:
        self._map_n = len(xyz)
        self.rec.log("world/points", rr.Points3D(xyz, colors=height_colors(xyz[:, 2]),
                                                 radii=0.01))

    # ------------------------------------------------------------------------------ at the end
    def finish(self, est: Trajectory, gt: Trajectory | None = None, align: Align = "se3",
               points: np.ndarray | None = None) -> None:
        """Log the final estimate of every frame, the final map and the ground truth aligned
        onto the estimate (as the ATE aligns them, inverted); then flush the recording."""
        rec = self.rec
        rec.log("world/trajectory", rr.LineStrips3D([est.p_wb]))
        if points is not None:
            self._log_map(np.asarray(points, dtype=np.float64).reshape(-1, 3))
        if gt is not None:
            try:
                _, _, info = associate_and_align(est.t_ns, est.p_wb, est.R_wb, gt, align)
            except EvaluationError as exc:
                log.warning("ground truth not logged: %s", exc)
            else:
                R_a, t_a = np.asarray(info["rotation"]), np.asarray(info["translation"])
                p = (gt.p_wb - t_a) @ R_a / info["scale"]  # inverse of s R_a p + t_a
                rec.log("world/groundtruth", rr.LineStrips3D([p], colors=[[40, 40, 40]]),
                        static=True)
        rec.flush()

    def close(self) -> None:
        """Flush and end the recording (the .rrd file is complete after this)."""
        self.rec.flush()
        self.rec.disconnect()
