"""The visual feedback loss (paper Eq. 13-14): patch pixels reprojected through the optimised
poses and inverse depths should look like their source patch.

Each edge's patch is a (2r+1)^2 pixel grid around its centre, all at the centre's inverse depth
(DPVO's fronto-parallel patch). Intensities are sampled bilinearly, so the loss is
differentiable in the poses and depths, and through the Gauss-Newton iterations that produced
them, in the front end's predicted targets and confidences. With ``zero_mean`` each patch's mean
is subtracted in both images first: an exposure change between the frames (EuRoC's cameras
adjust it) is not a reprojection error.
"""

from __future__ import annotations

import numpy as np
import torch

from avio.errors import ArgumentError
from avio.geometry.projection import reproject


def patch_offsets(radius: int, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """Pixel offsets (n, 2) of a (2r+1)^2 patch, row-major."""
    r = torch.arange(-radius, radius + 1, dtype=dtype)
    v, u = torch.meshgrid(r, r, indexing="ij")
    return torch.stack([u.reshape(-1), v.reshape(-1)], -1)


def grey_image(image_u8: np.ndarray, blur_sigma: float = 0.0) -> torch.Tensor:
    """A uint8 grey frame as float32 intensities in [0, 1], optionally Gaussian-blurred (a
    wider basin for the loss's image gradients)."""
    if image_u8.ndim != 2:
        raise ArgumentError(f"expected a grey (H, W) image, got shape {image_u8.shape}")
    img = image_u8.astype(np.float32) / 255.0
    if blur_sigma > 0:
        import cv2

        img = cv2.GaussianBlur(img, (0, 0), blur_sigma)
    return torch.from_numpy(np.ascontiguousarray(img))


def sample_bilinear(images: torch.Tensor, frame: torch.Tensor, uv: torch.Tensor
                    ) -> tuple[torch.Tensor, torch.Tensor]:
    """Intensities (N,) of ``images`` (F, H, W) at pixels ``uv`` (N, 2) of frames ``frame``
    (N,), bilinear and differentiable in ``uv``; and a mask of samples inside the image."""
    F, H, W = images.shape
    u, v = uv[:, 0], uv[:, 1]
    inside = (u >= 0) & (v >= 0) & (u <= W - 1) & (v <= H - 1) & torch.isfinite(uv).all(-1)
    uc = torch.where(inside, u, torch.zeros_like(u)).clamp(0, W - 1)
    vc = torch.where(inside, v, torch.zeros_like(v)).clamp(0, H - 1)
    u0 = uc.detach().floor().clamp(max=W - 2).long()
    v0 = vc.detach().floor().clamp(max=H - 2).long()
    wu, wv = uc - u0.to(uc.dtype), vc - v0.to(vc.dtype)
    flat = images.reshape(F, H * W)
    base = v0 * W + u0

    def at(offset: int) -> torch.Tensor:
        return flat[frame, base + offset].to(uv.dtype)

    top = at(0) * (1 - wu) + at(1) * wu
    bottom = at(W) * (1 - wu) + at(W + 1) * wu
    return top * (1 - wv) + bottom * wv, inside


def photometric_loss(
    images: torch.Tensor, R_wb: torch.Tensor, t_wb: torch.Tensor, inv_depth: torch.Tensor,
    patch_uv: torch.Tensor, patch_frame: torch.Tensor, edge_patch: torch.Tensor,
    edge_dst: torch.Tensor, intrinsics: torch.Tensor, T_bc: torch.Tensor,
    radius: int = 1, zero_mean: bool = True,
) -> tuple[torch.Tensor, int]:
    """Mean absolute intensity difference (Eq. 13) over the patch pixels of every edge whose
    whole patch lands inside both images and in front of the target camera; and the number of
    edges used. Frames index ``images``, ``R_wb``, ``t_wb`` by window position."""
    off = patch_offsets(radius, dtype=R_wb.dtype).to(R_wb.device)
    n = off.shape[0]
    E = edge_patch.shape[0]
    if E == 0:
        return R_wb.sum() * 0.0, 0
    src_uv = (patch_uv[edge_patch].to(R_wb.dtype)[:, None, :] + off).reshape(-1, 2)
    src = patch_frame[edge_patch].repeat_interleave(n)
    dst = edge_dst.repeat_interleave(n)
    d = inv_depth[edge_patch].clamp_min(1e-6).repeat_interleave(n)
    uv, front = reproject(R_wb, t_wb, T_bc.to(R_wb.dtype), intrinsics.to(R_wb.dtype), src_uv, d,
                          src, dst)
    return _patch_difference(images, src, src_uv, dst, uv, front, E, zero_mean)


def match_photometric_loss(
    images: torch.Tensor, src_uv: torch.Tensor, src_frame: torch.Tensor,
    target_uv: torch.Tensor, dst_frame: torch.Tensor, radius: int = 1, zero_mean: bool = True,
    weight: torch.Tensor | None = None,
) -> tuple[torch.Tensor, int]:
    """The same patch difference at the front end's predicted targets (E,2) themselves, not at
    the solver's reprojection: a direct photometric check of each match (the patch moved
    rigidly, as KLT assumes), differentiable in ``target_uv``. ``weight`` (E,), constants:
    a weighted mean over the edges instead of the plain one."""
    off = patch_offsets(radius, dtype=target_uv.dtype).to(target_uv.device)
    n, E = off.shape[0], target_uv.shape[0]
    if E == 0:
        return target_uv.sum() * 0.0, 0
    src = (src_uv.to(target_uv.dtype)[:, None, :] + off).reshape(-1, 2)
    dst = (target_uv[:, None, :] + off).reshape(-1, 2)
    ok = torch.ones(E * n, dtype=torch.bool, device=target_uv.device)
    return _patch_difference(images, src_frame.repeat_interleave(n), src,
                             dst_frame.repeat_interleave(n), dst, ok, E, zero_mean, weight)


def _patch_difference(images: torch.Tensor, src: torch.Tensor, src_uv: torch.Tensor,
                      dst: torch.Tensor, dst_uv: torch.Tensor, valid: torch.Tensor, E: int,
                      zero_mean: bool, weight: torch.Tensor | None = None
                      ) -> tuple[torch.Tensor, int]:
    """Mean |I_dst(dst_uv) - I_src(src_uv)| over the E patches (n pixels each, flattened)
    valid and inside both images in every pixel (weighted by ``weight`` (E,) when given); and
    how many patches that is."""
    I_t, in_t = sample_bilinear(images, dst, dst_uv)
    I_s, in_s = sample_bilinear(images, src, src_uv.detach())
    n = I_t.shape[0] // E
    ok = (valid & in_t & in_s).reshape(E, n).all(-1)
    if not bool(ok.any()):
        return dst_uv.sum() * 0.0, 0
    I_t, I_s = I_t.reshape(E, n)[ok], I_s.reshape(E, n)[ok]
    if zero_mean:
        I_t = I_t - I_t.mean(-1, keepdim=True)
        I_s = I_s - I_s.mean(-1, keepdim=True)
    if weight is None:
        return (I_t - I_s).abs().mean(), int(ok.sum())
    w = weight.detach().to(I_t.dtype)[ok]
    err = (I_t - I_s).abs().mean(-1)
    return (w * err).sum() / w.sum().clamp_min(1e-12), int(ok.sum())


def huber(dist: torch.Tensor, delta: float) -> torch.Tensor:
    """Huber penalty of distances ``dist`` (quadratic below ``delta``, linear above, scaled so
    that its slope is 1 beyond ``delta``): the geometric losses of the teacher and the replay."""
    return torch.where(dist < delta, 0.5 * dist**2 / delta, dist - 0.5 * delta)
