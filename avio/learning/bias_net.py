"""IMU bias predictor (paper module D): normalisation, FC, GRU, FC, batched over intervals.

The previous optimised bias is normalised and encoded by an FC layer into the GRU's initial
hidden state; each IMU sample of the interval is normalised, concatenated with the normalised
previous bias and encoded by an FC layer as the GRU input; the GRU state after the interval's
last valid sample goes through the output FC layer. The output is a *correction* to the previous
bias (scaled back to physical units), and the output layer starts at zero, so the untrained
network predicts the random-walk mean, b_hat_k = b_{k-1}.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from avio.data.types import ImuSamples
from avio.errors import ArgumentError, ConfigError, WeightsError
from avio.learning.module_file import load_weights, meta_path, read_meta, save_module

META_FORMAT = "avio.bias_net/1"


@dataclass(frozen=True)
class BiasNormalization:
    """Normalisation constants: x_n = (x - mean) / std for IMU samples, b_n = b / scale for bias.

    The network's output is a correction in units of ``correction_*_scale`` (how far the bias
    may move from the previous one in one step), separate from the bias magnitude scales.
    """

    acc_mean: tuple[float, float, float] = (0.0, 0.0, 0.0)
    acc_std: tuple[float, float, float] = (9.81, 9.81, 9.81)
    gyro_mean: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gyro_std: tuple[float, float, float] = (1.0, 1.0, 1.0)
    bias_acc_scale: tuple[float, float, float] = (0.1, 0.1, 0.1)  # m/s^2
    bias_gyro_scale: tuple[float, float, float] = (0.01, 0.01, 0.01)  # rad/s
    correction_acc_scale: tuple[float, float, float] = (0.1, 0.1, 0.1)  # m/s^2
    correction_gyro_scale: tuple[float, float, float] = (1e-3, 1e-3, 1e-3)  # rad/s

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            v = np.asarray(value, dtype=np.float64)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise ConfigError(f"BiasNormalization.{name} needs 3 finite values, got {value}")
            if not name.endswith("mean") and not np.all(v > 0):
                raise ConfigError(f"BiasNormalization.{name} must be positive, got {value}")

    @staticmethod
    def from_samples(
        imu: ImuSamples, **bias_scales: tuple[float, float, float]
    ) -> BiasNormalization:
        """IMU mean/std from a recording (std floored at 1e-3); bias/correction scales as given
        or default."""
        def t(x: np.ndarray) -> tuple[float, float, float]:
            return (float(x[0]), float(x[1]), float(x[2]))

        return BiasNormalization(
            acc_mean=t(imu.acc.mean(0)), acc_std=t(np.maximum(imu.acc.std(0), 1e-3)),
            gyro_mean=t(imu.gyro.mean(0)), gyro_std=t(np.maximum(imu.gyro.std(0), 1e-3)),
            **bias_scales,
        )


class BiasNet(nn.Module):
    """GRU bias predictor: (interval IMU, previous bias) -> predicted bias (b_hat_a, b_hat_g)."""

    def __init__(self, hidden: int = 64, norm: BiasNormalization | None = None) -> None:
        super().__init__()
        if hidden < 1:
            raise ConfigError(f"hidden size must be >= 1, got {hidden}")
        self.hidden = int(hidden)
        self.norm = norm or BiasNormalization()
        for name, value in asdict(self.norm).items():
            self.register_buffer(name, torch.tensor(value, dtype=torch.float32), persistent=False)
        self.encode_bias = nn.Linear(6, hidden)
        self.encode_input = nn.Linear(12, hidden)
        self.gru = nn.GRU(hidden, hidden, batch_first=True)
        self.head = nn.Linear(hidden, 6)
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)

    def _norm_bias(self, ba: torch.Tensor, bg: torch.Tensor) -> torch.Tensor:
        return torch.cat([ba / self.bias_acc_scale.to(ba), bg / self.bias_gyro_scale.to(bg)], -1)

    def forward(
        self, acc: torch.Tensor, gyro: torch.Tensor, mask: torch.Tensor | None,
        prev_bias_acc: torch.Tensor, prev_bias_gyro: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Predicted (bias_acc, bias_gyro), each (B, 3), from (B, N, 3) samples and (B, 3) biases.

        ``mask`` (B, N) marks valid samples (a valid prefix per row, as ``intervals_from_samples``
        pads); rows without a valid sample return the previous bias unchanged.
        """
        B, N = acc.shape[:2]
        if gyro.shape != acc.shape or acc.shape[-1] != 3:
            raise ArgumentError(f"acc and gyro must be (B, N, 3), got {tuple(acc.shape)}, "
                             f"{tuple(gyro.shape)}")
        if prev_bias_acc.shape != (B, 3) or prev_bias_gyro.shape != (B, 3):
            raise ArgumentError("previous biases must be (B, 3)")
        dtype = self.head.weight.dtype
        a = ((acc.to(dtype) - self.acc_mean.to(dtype)) / self.acc_std.to(dtype))
        w = ((gyro.to(dtype) - self.gyro_mean.to(dtype)) / self.gyro_std.to(dtype))
        b_n = self._norm_bias(prev_bias_acc.to(dtype), prev_bias_gyro.to(dtype))
        h0 = torch.tanh(self.encode_bias(b_n))[None]  # (1, B, H)
        x = torch.cat([a, w, b_n[:, None].expand(B, N, 6)], -1)
        out, _ = self.gru(torch.relu(self.encode_input(x)), h0.contiguous())
        if mask is None:
            lengths = torch.full((B,), N, dtype=torch.long, device=acc.device)
        else:
            if mask.shape != (B, N):
                raise ArgumentError(f"mask must be (B, N) = {(B, N)}, got {tuple(mask.shape)}")
            lengths = mask.sum(1)
        last = (lengths - 1).clamp_min(0)
        h = out[torch.arange(B, device=acc.device), last]
        h = torch.where((lengths > 0)[:, None], h, h0[0])
        delta = self.head(h)
        has = (lengths > 0).to(dtype)[:, None]
        d_a = delta[:, :3] * self.correction_acc_scale.to(dtype) * has
        d_g = delta[:, 3:] * self.correction_gyro_scale.to(dtype) * has
        return (prev_bias_acc + d_a.to(prev_bias_acc.dtype),
                prev_bias_gyro + d_g.to(prev_bias_gyro.dtype))

    # ---- persistence ---------------------------------------------------------------------
    def meta(self) -> dict:
        """JSON-able description: format, sizes and normalisation constants."""
        return {"format": META_FORMAT, "hidden": self.hidden, "norm": asdict(self.norm)}

    def save(self, path: str | Path) -> None:
        """Weights to ``path`` (safetensors) and meta to ``path`` + ``.json``, atomically."""
        save_module(path, self, self.meta())

    @staticmethod
    def load(path: str | Path) -> BiasNet:
        """A network from ``save``'s two files; ``WeightsError`` names the file and the problem."""
        path = Path(path)
        meta = read_meta(path, META_FORMAT)
        try:
            net = BiasNet(int(meta["hidden"]),
                          BiasNormalization(**{k: tuple(v) for k, v in meta["norm"].items()}))
        except (KeyError, TypeError, ConfigError) as exc:
            raise WeightsError(meta_path(path), f"bad metadata ({exc})") from None
        load_weights(path, net)
        return net



