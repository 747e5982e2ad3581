"""(A) Feature encoder: a DPVO-style residual CNN that maps a grey image to 1/4-resolution features.

Two instances are used: a *matching* encoder (instance-normalised, correlated across frames) and a
*context* encoder (no normalisation, read once per patch). Feature pixel ``i`` sits over image
pixel ``4 i`` (stride-2 convolutions with centred kernels), so feature coordinates are image
coordinates divided by 4.
"""

from __future__ import annotations

import torch
from torch import nn

from avio.errors import ArgumentError, ConfigError

STRIDE = 4  # image pixels per feature pixel


def _norm(kind: str, channels: int) -> nn.Module:
    if kind == "instance":
        return nn.InstanceNorm2d(channels)
    if kind == "none":
        return nn.Identity()
    raise ConfigError(f"unknown norm {kind!r}")


class ResidualBlock(nn.Module):
    """Two 3x3 convolutions with a skip connection (1x1 projection when the shape changes)."""

    def __init__(self, c_in: int, c_out: int, stride: int, norm: str) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, padding=1)
        self.norm1, self.norm2 = _norm(norm, c_out), _norm(norm, c_out)
        self.relu = nn.ReLU(inplace=True)
        self.skip: nn.Module = nn.Identity()
        if stride != 1 or c_in != c_out:
            self.skip = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride=stride), _norm(norm, c_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.relu(self.norm1(self.conv1(x)))
        y = self.relu(self.norm2(self.conv2(y)))
        return self.relu(self.skip(x) + y)


class FeatureEncoder(nn.Module):
    """Grey image batch (B,1,H,W) float -> features (B, out_dim, H/4, W/4).

    ``width`` is the base channel count (DPVO: 32); the second stage uses twice that.
    """

    def __init__(self, out_dim: int, width: int, norm: str) -> None:
        super().__init__()
        self.stem = nn.Sequential(
            nn.Conv2d(1, width, 7, stride=2, padding=3), _norm(norm, width), nn.ReLU(inplace=True)
        )
        self.stage1 = nn.Sequential(
            ResidualBlock(width, width, 1, norm), ResidualBlock(width, width, 1, norm)
        )
        self.stage2 = nn.Sequential(
            ResidualBlock(width, 2 * width, 2, norm), ResidualBlock(2 * width, 2 * width, 1, norm)
        )
        self.head = nn.Conv2d(2 * width, out_dim, 1)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        if image.ndim != 4 or image.shape[1] != 1:
            raise ArgumentError(f"expected (B,1,H,W) images, got {tuple(image.shape)}")
        if image.shape[-1] % 8 or image.shape[-2] % 8:
            raise ConfigError(f"image size {tuple(image.shape[-2:])} must be divisible by 8")
        return self.head(self.stage2(self.stage1(self.stem(image))))


def normalize_image(image_u8: torch.Tensor) -> torch.Tensor:
    """uint8 grey images (B,H,W) -> float network input (B,1,H,W) centred near zero."""
    return (image_u8.float()[:, None] / 255.0 - 0.5) / 0.25
