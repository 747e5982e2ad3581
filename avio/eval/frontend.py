"""Front-end quality on sequences with ground truth: end-point error before and after matching.

Protocol (same patches and edges for every front end): clips of ``clip_len`` frames; per frame
``patches`` patch centres (gradient-biased, on pixels with ground-truth depth); every patch is
linked to every other frame of its clip; the initial reprojection goes through poses and
inverse depths perturbed as in pre-training. Only edges whose ground-truth match is visible
(in the image, not occluded) and whose initial error is below ``max_init_epe_px`` count.
Errors are at the images' full resolution.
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
            conf_all.append(edges.confidence.mean(-1))
            clips += 1
    a0, a1, c = (torch.cat(x).double().numpy() for x in (e0, e1, conf_all))
    rho = spearmanr(c, a1).statistic if len(a1) > 2 else float("nan")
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
    }


def protocol_dict(protocol: EvalProtocol) -> dict:
    """The protocol as plain JSON-able values."""
    return asdict(protocol)
