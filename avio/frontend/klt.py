"""Classic front end: OpenCV pyramidal Lucas-Kanade tracking from each patch to each target.

Tracking starts from the edge's initial reprojection (``OPTFLOW_USE_INITIAL_FLOW``), is checked
by tracking back to the source (forward-backward check), and the confidence per axis is
``exp(-|fb error| / fb_sigma)``; failed or inconsistent tracks keep the initial pixel with a
near-zero confidence, so the back end ignores them.

A match depends on the state only through its starting point, so results are cached per
(patch, target frame): when the new starting point lies within ``reuse_px`` of the cached
match, LK would converge there again and the cached match is returned (in the tracking loop
only the edges into the newest frame are tracked afresh).
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from avio.errors import ArgumentError
from avio.frontend.edges import EdgeSet, PatchSet

MIN_CONF = 1e-3


def _pixel_keys(uv: np.ndarray) -> np.ndarray:
    """One int64 per patch pixel: (u, v) rounded to 1/16 px (half to even, as ``round``)."""
    q = np.rint(uv.astype(np.float64) * 16).astype(np.int64)
    return (q[:, 0] << 24) + (q[:, 1] + (1 << 23))


class _PairCache:
    """The matches of one (source, target) frame pair, rows sorted by patch-pixel key."""

    def __init__(self) -> None:
        self.key = np.zeros(0, dtype=np.int64)
        self.target = np.zeros((0, 2))
        self.conf = np.zeros((0, 2))
        self.ok = np.zeros(0, dtype=bool)

    def find(self, keys: np.ndarray) -> np.ndarray:
        """Row of each key, -1 where absent."""
        if self.key.size == 0:
            return np.full(keys.shape, -1, dtype=np.int64)
        pos = np.minimum(np.searchsorted(self.key, keys), self.key.size - 1)
        return np.where(self.key[pos] == keys, pos, -1)

    def store(self, keys: np.ndarray, target: np.ndarray, conf: np.ndarray, ok: np.ndarray
              ) -> None:
        """Insert or overwrite rows (a key given twice keeps its last value)."""
        last = keys.size - 1 - np.unique(keys[::-1], return_index=True)[1]
        keys, target, conf, ok = keys[last], target[last], conf[last], ok[last]
        row = self.find(keys)
        old = row >= 0
        self.target[row[old]], self.conf[row[old]], self.ok[row[old]] = (
            target[old], conf[old], ok[old])
        new = ~old
        if new.any():
            key = np.concatenate([self.key, keys[new]])
            order = np.argsort(key, kind="stable")
            self.key = key[order]
            self.target = np.concatenate([self.target, target[new]])[order]
            self.conf = np.concatenate([self.conf, conf[new]])[order]
            self.ok = np.concatenate([self.ok, ok[new]])[order]


class KltFrontend:
    """Pyramidal LK over stored full-resolution frames; fills :class:`EdgeSet`."""

    name = "klt"
    confidence_power = 1.0  # its confidences sit near 1; a higher power made MH_01 worse

    def __init__(self, win_size: int = 21, levels: int = 3, fb_threshold_px: float = 1.0,
                 fb_sigma_px: float = 0.5, max_corners_quality: float = 0.01,
                 reuse_px: float = 1.0) -> None:
        self.win = (win_size, win_size)
        self.levels, self.fb_threshold, self.fb_sigma = levels, fb_threshold_px, fb_sigma_px
        self.quality = max_corners_quality
        self.criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)
        self.frames: dict[int, np.ndarray] = {}
        self.reuse_px = reuse_px
        # (src, dst) -> the matches of that frame pair, by patch pixel (1/16 px)
        self.cache: dict[tuple[int, int], _PairCache] = {}

    def add_frame(self, frame_id: int, image: np.ndarray) -> None:
        if image.ndim != 2 or image.dtype != np.uint8:
            raise ArgumentError(f"expected a grey uint8 image, got {image.dtype} {image.shape}")
        self.remove_frame(frame_id)  # a replaced image invalidates its cached matches
        self.frames[int(frame_id)] = image

    def remove_frame(self, frame_id: int) -> None:
        f = int(frame_id)
        self.frames.pop(f, None)
        for pair in [p for p in self.cache if f in p]:
            del self.cache[pair]

    def select_patches(self, frame_id: int, n: int, generator: torch.Generator | None = None
                       ) -> torch.Tensor:
        """Shi-Tomasi corners (strongest first), padded with random pixels if too few."""
        img = self.frames[int(frame_id)]
        h, w = img.shape
        pts = cv2.goodFeaturesToTrack(img, n, self.quality, 8, blockSize=7)
        uv = np.zeros((0, 2), np.float32) if pts is None else pts.reshape(-1, 2)
        if len(uv) < n:
            g = generator if generator is not None else torch.Generator().manual_seed(0)
            extra = torch.rand(n - len(uv), 2, generator=g) * torch.tensor([w - 9.0, h - 9.0]) + 4
            uv = np.concatenate([uv, extra.numpy()])
        return torch.from_numpy(uv[:n].astype(np.float32))

    def _track(self, src: np.ndarray, dst: np.ndarray, p0: np.ndarray, p1: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        flags = cv2.OPTFLOW_USE_INITIAL_FLOW
        p1f, st_f, _ = cv2.calcOpticalFlowPyrLK(src, dst, p0, p1.copy(), winSize=self.win,
                                                maxLevel=self.levels, criteria=self.criteria,
                                                flags=flags)
        p0b, st_b, _ = cv2.calcOpticalFlowPyrLK(dst, src, p1f, p0.copy(), winSize=self.win,
                                                maxLevel=self.levels, criteria=self.criteria,
                                                flags=flags)
        fb = np.abs(p0b - p0).reshape(-1, 2)
        ok = ((st_f[:, 0] == 1) & (st_b[:, 0] == 1)
              & (np.linalg.norm(fb, axis=1) < self.fb_threshold))
        return p1f, fb, ok

    def predict(self, patches: PatchSet, edge_patch: torch.Tensor, edge_dst: torch.Tensor,
                init_uv: torch.Tensor) -> EdgeSet:
        e = edge_patch.shape[0]
        target = init_uv.detach().double().clone()
        conf = torch.full((e, 2), MIN_CONF, dtype=torch.float64)
        src = patches.frame[edge_patch].numpy()
        dst = edge_dst.numpy()
        # edges grouped by (source, target) pair, pairs in increasing order, edges in order
        pair = src.astype(np.int64) * (int(dst.max(initial=0)) + 1) + dst
        order = np.argsort(pair, kind="stable")
        _, starts = np.unique(pair[order], return_index=True)
        for a, b in zip(starts, [*starts[1:], e], strict=True):
            sel = torch.from_numpy(order[a:b])
            s, d = int(src[order[a]]), int(dst[order[a]])
            if s not in self.frames or d not in self.frames:
                raise KeyError(f"frame {s if s not in self.frames else d} was never added")
            p0 = patches.uv[edge_patch[sel]].detach().numpy().astype(np.float32).reshape(-1, 2)
            p1 = init_uv[sel].detach().numpy().astype(np.float32).reshape(-1, 2)
            cache = self.cache.setdefault((s, d), _PairCache())
            keys = _pixel_keys(p0)
            row = cache.find(keys)
            hit = row >= 0
            hit[hit] = np.linalg.norm(cache.target[row[hit]] - p1[hit], axis=1) < self.reuse_px
            out_t = np.zeros((len(keys), 2))
            out_c = np.zeros((len(keys), 2))
            out_ok = np.zeros(len(keys), dtype=bool)
            out_t[hit], out_c[hit], out_ok[hit] = (cache.target[row[hit]], cache.conf[row[hit]],
                                                   cache.ok[row[hit]])
            fi = np.nonzero(~hit)[0]
            if fi.size:
                p1f, fb, ok = self._track(self.frames[s], self.frames[d],
                                          p0[fi].reshape(-1, 1, 2), p1[fi].reshape(-1, 1, 2))
                out_t[fi] = p1f.reshape(-1, 2)
                out_c[fi] = np.clip(np.exp(-fb.reshape(-1, 2) / self.fb_sigma), MIN_CONF,
                                    1 - MIN_CONF)
                out_ok[fi] = ok
                cache.store(keys[fi], out_t[fi], out_c[fi], out_ok[fi])
            idx = sel[torch.from_numpy(out_ok)]
            target[idx] = torch.from_numpy(out_t[out_ok])
            conf[idx] = torch.from_numpy(out_c[out_ok])
        dtype = init_uv.dtype
        return EdgeSet(patches, edge_patch, edge_dst, init_uv, target.to(dtype), conf.to(dtype))
