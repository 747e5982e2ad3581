"""Front-end quality on sequences with ground truth: end-point error before and after matching.

Protocol (same patches and edges for every front end): clips of ``clip_len`` frames; per frame
``patches`` patch centres (gradient-biased, on pixels with ground-truth depth); every patch is
linked to every other frame of its clip; the initial reprojection goes through poses and
inverse depths perturbed as in pre-training. Only edges whose ground-truth match is visible
(in the image, not occluded) and whose initial error is below ``max_init_epe_px`` count.
Errors are at the images' full resolution.

Along the epipolar line (the direction the true match moves when the patch's depth changes)
the evaluation also asks how much of the start's error survives the front end: the
least-squares slope of the predicted error on the initial one, for starts under 0.3 px (a
tracker's regime: its reprojections are that close) and for 0.3-4 px. 0 is a front end that
finds the match whatever its start, 1 one that echoes its start; and the median signed error
along that line (positive: the match placed as if the point were nearer). A front end that
echoes small errors along that line, or leans one way on it, biases the tracker's depths and
metric scale. These starts are independent of one another; a tracker's small offsets, coherent
across its window, were echoed far more (about half; docs/scale.md).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np
import torch
from scipy.stats import spearmanr
from tqdm import tqdm

from avio.frontend.edges import Frontend, PatchSet
from avio.geometry.projection import reproject
from avio.learning.edge_problem import Perturbation, TrainSettings, build_problem
from avio.learning.encoder import normalize_image
from avio.learning.flow_data import ClipDataset, FlowSequence
from avio.learning.patchify import gradient_score


@dataclass(frozen=True)
class EvalProtocol:
    """Clip sampling and perturbation of the evaluation."""

    clips_per_sequence: int = 8
    clip_len: int = 5
    patches: int = 48
    max_stride: int = 2
    max_init_epe_px: float = 24.0
    seed: int = 12345
    perturbation: Perturbation = Perturbation()


def evaluate(frontend: Frontend, sequences: list[FlowSequence], protocol: EvalProtocol
             ) -> dict[str, float]:
    """Median/mean EPE before and after ``frontend``, 1-px ratio, confidence-error correlation."""
    settings = TrainSettings(perturbation=protocol.perturbation, n_fixed=1,
                             max_init_epe_px=protocol.max_init_epe_px)
    e0, e1, conf_all, n_total, seconds = [], [], [], 0, 0.0
    along0, along1 = [], []  # initial and predicted errors along the epipolar line
    clips = 0
    for si, seq in enumerate(tqdm(sequences, desc=f"eval {frontend.name}", leave=False)):
        ds = ClipDataset([seq], protocol.clip_len, protocol.clips_per_sequence,
                         seed=protocol.seed + 7919 * si, max_stride=protocol.max_stride,
                         augment=False)
        for ci in range(len(ds)):
            clip = ds[ci]
            gen = torch.Generator().manual_seed(protocol.seed * 31 + 1009 * si + ci)
            score = gradient_score(normalize_image(clip.images))
            pb = build_problem(clip, score, protocol.patches, settings, gen)
            src = pb.patch_frame[pb.edge_patch]
            init_uv, front = reproject(pb.R0, pb.t0, clip.T_bc, clip.intrinsics,
                                       pb.patch_uv[pb.edge_patch], pb.d0[pb.edge_patch], src,
                                       pb.edge_dst)
            epe0 = (init_uv - pb.gt_uv).norm(dim=-1)
            h, w = clip.images.shape[1:]
            in_img = ((init_uv[:, 0] >= 0) & (init_uv[:, 0] <= w - 1) & (init_uv[:, 1] >= 0)
                      & (init_uv[:, 1] <= h - 1))
            keep = pb.gt_valid & front & in_img & (epe0 < protocol.max_init_epe_px)
            n_total += int((pb.gt_valid & front).sum())
            ep, ed = pb.edge_patch[keep], pb.edge_dst[keep]
            patches = PatchSet(pb.patch_frame, pb.patch_uv, pb.d0)
            for f in range(clip.images.shape[0]):
                frontend.add_frame(f, clip.images[f].numpy())
            t0 = time.perf_counter()
            edges = frontend.predict(patches, ep, ed, init_uv[keep])
            seconds += time.perf_counter() - t0
            for f in range(clip.images.shape[0]):
                frontend.remove_frame(f)
            e0.append(epe0[keep])
            e1.append((edges.target_uv - pb.gt_uv[keep]).norm(dim=-1))
            d, ok = epipolar_directions(clip, pb, keep)
            along0.append(((init_uv[keep] - pb.gt_uv[keep]) * d).sum(-1)[ok])
            along1.append(((edges.target_uv.to(d.dtype) - pb.gt_uv[keep]) * d).sum(-1)[ok])
            conf_all.append(edges.confidence.mean(-1))
            clips += 1
    a0, a1, c = (torch.cat(x).double().numpy() for x in (e0, e1, conf_all))
    rho = spearmanr(c, a1).statistic if len(a1) > 2 else float("nan")
    p0, p1 = (torch.cat(x).double().numpy() for x in (along0, along1))
    return {
        "clips": clips,
        "edges": int(len(a1)),
        "edges_excluded_large_initial_error": int(n_total - len(a1)),
        "median_epe_initial_px": float(np.median(a0)),
        "median_epe_predicted_px": float(np.median(a1)),
        "mean_epe_initial_px": float(a0.mean()),
        "mean_epe_predicted_px": float(a1.mean()),
        "within_1px_ratio": float((a1 < 1.0).mean()),
        "within_1px_ratio_initial": float((a0 < 1.0).mean()),
        "median_reduction_ratio": float(np.median(a1) / np.median(a0)),
        "confidence_error_spearman": float(rho),
        "ms_per_1000_edges": float(1000 * 1000 * seconds / max(len(a1), 1)),
        "median_epipolar_initial_px": _median(np.abs(p0)),
        "median_epipolar_predicted_px": _median(np.abs(p1)),
        "median_epipolar_signed_predicted_px": _median(p1),
        "epipolar_echo_under_0.3px": start_echo(p0, p1, 0.0, 0.3),
        "epipolar_echo_0.3_4px": start_echo(p0, p1, 0.3, 4.0),
    }


def epipolar_directions(clip: object, pb: object, keep: torch.Tensor
                        ) -> tuple[torch.Tensor, torch.Tensor]:
    """Unit directions (E,2) in which the true matches of the edges ``keep`` of problem ``pb``
    move when their patches' inverse depths grow (the epipolar line through the truth), and
    where that is defined (the true poses give the match a parallax)."""
    ep, ed = pb.edge_patch[keep], pb.edge_dst[keep]
    src = pb.patch_frame[ep]
    uv1, _ = reproject(clip.R_wb, clip.t_wb, clip.T_bc, clip.intrinsics, pb.patch_uv[ep],
                       pb.inv_depth_gt[ep] * 1.01, src, ed)
    step = uv1.double() - pb.gt_uv[keep].double()
    norm = step.norm(dim=-1)
    ok = norm > 1e-3  # 1 % of inverse depth moves the match by at least 1/1000 px
    return step / norm.clamp_min(1e-12)[:, None], ok


def _median(x: np.ndarray) -> float:
    return float(np.median(x)) if len(x) else float("nan")


def start_echo(initial: np.ndarray, predicted: np.ndarray, lo: float, hi: float) -> float:
    """Least-squares slope of ``predicted`` on ``initial`` (signed errors) over the starts with
    ``lo <= |initial| < hi``: the fraction of such a start error the prediction keeps; nan
    with fewer than 10 of them."""
    m = (np.abs(initial) >= lo) & (np.abs(initial) < hi)
    if m.sum() < 10:
        return float("nan")
    x, y = initial[m], predicted[m]
    return float((x * y).sum() / (x * x).sum())


def protocol_dict(protocol: EvalProtocol) -> dict:
    """The protocol as plain JSON-able values."""
    return asdict(protocol)
