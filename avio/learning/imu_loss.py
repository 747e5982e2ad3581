"""Online learning of the bias predictor with the IMU loss (paper Eq. 15-18).

One step per interval, in this order so nothing is seen twice: predict the bias of interval k
from its IMU and the previous bias, preintegrate with it, score it, *then* take the gradient
step on the loss of that interval. The optimised states (VIBA output) drive the loss; ground
truth can stand in for them in evaluation (``avio.eval.imu_bias.evaluate_bias_models``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tqdm import tqdm

from avio.data.types import ImuNoise
from avio.imu.preintegration import preintegrate
from avio.imu.residuals import imu_loss
from avio.learning.bias_net import BiasNet


@dataclass
class OnlineStep:
    """What one online step produced: the bias predicted before learning, and the loss."""

    bias_acc: torch.Tensor  # (B, 3) predicted (detached)
    bias_gyro: torch.Tensor
    loss: float


class OnlineBiasLearner:
    """Adam on the bias network, one step per interval batch (lr 1e-4 as in the paper)."""

    def __init__(self, net: BiasNet, params: ImuNoise, lr: float = 1e-4,
                 dtype: torch.dtype = torch.float32) -> None:
        self.net = net
        self.params = params
        self.dtype = dtype
        self.optimizer = torch.optim.Adam(net.parameters(), lr=lr)
        self.steps = 0

    def step(
        self, acc: torch.Tensor, gyro: torch.Tensor, dt: torch.Tensor, mask: torch.Tensor | None,
        prev_bias_acc: torch.Tensor, prev_bias_gyro: torch.Tensor,
        states: tuple[torch.Tensor, ...], learn: bool = True,
    ) -> OnlineStep:
        """Predict the bias of these intervals, then (if ``learn``) step on their IMU loss.

        ``states`` = (R_i, p_i, v_i, R_j, p_j, v_j), the optimised (or ground-truth) states.
        """
        d = self.dtype
        ba, bg = self.net(acc.to(d), gyro.to(d), mask, prev_bias_acc.to(d), prev_bias_gyro.to(d))
        pred = (ba.detach().clone(), bg.detach().clone())
        pre = preintegrate(acc.to(d), gyro.to(d), dt.to(d), ba, bg, self.params, mask=mask)
        loss = imu_loss(*(s.to(d) for s in states), pre, self.params.gravity_vector)
        if learn:
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            self.steps += 1
        return OnlineStep(pred[0], pred[1], float(loss.detach()))


def run_online(
    learner: OnlineBiasLearner,
    acc: torch.Tensor, gyro: torch.Tensor, dt: torch.Tensor, mask: torch.Tensor,
    states: tuple[torch.Tensor, ...], init_bias_acc: torch.Tensor, init_bias_gyro: torch.Tensor,
    feedback: bool = True, progress: bool = False, learn_mask=None,  # noqa: ANN001
) -> tuple[torch.Tensor, torch.Tensor, list[float]]:
    """One pass over K intervals in time order; returns the (K, 3) biases predicted online.

    The previous bias fed to the network stands in for the previous VIBA estimate: with
    ``feedback`` it is the network's own last prediction, starting from ``init_bias_*`` (3,);
    without, it stays ``init_bias_*`` (an anchor, e.g. the initialiser's estimate).
    ``learn_mask`` (K,) bool: intervals whose states are unusable are predicted but not learned.
    """
    K = acc.shape[0]
    prev_a, prev_g = init_bias_acc.reshape(1, 3), init_bias_gyro.reshape(1, 3)
    out_a, out_g, losses = [], [], []
    for k in tqdm(range(K), disable=not progress, desc="online bias", leave=False, mininterval=2):
        s = learner.step(acc[k:k + 1], gyro[k:k + 1], dt[k:k + 1], mask[k:k + 1], prev_a, prev_g,
                         tuple(x[k:k + 1] for x in states),
                         learn=True if learn_mask is None else bool(learn_mask[k]))
        out_a.append(s.bias_acc)
        out_g.append(s.bias_gyro)
        losses.append(s.loss)
        if feedback:
            prev_a, prev_g = s.bias_acc, s.bias_gyro
    return torch.cat(out_a), torch.cat(out_g), losses
