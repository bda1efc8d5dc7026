"""MuZero's K-step unrolled loss."""


from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F

from recede.algos.muzero._replay import MuZeroBatch
from recede.models._muzero import MuZeroNet, scalar_to_support, scale_gradient, support_to_scalar

__all__ = ["muzero_loss"]


# ------------------------------------------------------------------------------------------ loss
def muzero_loss(net: MuZeroNet, batch: MuZeroBatch, *, value_loss_weight: float = 0.25) -> tuple[torch.Tensor,
                                                                                                  dict[str, Any]]:
    """MuZero's K-step unrolled loss on ``batch``: ``(loss, info)``.

    Cross-entropy of the categorical reward and value against two-hot ``h``-transformed targets and of
    the policy against the search's policy, summed over the unroll; the gradient into each dynamics
    step is halved and each unrolled step's loss is scaled by ``1/K`` (MuZero's pseudocode). ``info``
    holds the parts and ``priority [N]`` (``|predicted value - target|`` at the root).
    """
    S = net.support_size
    K = batch.actions.shape[1]
    s = net.represent(batch.obs)
    logits, vlog = net.predict(s)

    def ce(lg: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        return -(target * F.log_softmax(lg, -1)).sum(-1)

    v_loss = ce(vlog, scalar_to_support(batch.values[:, 0], S)) * batch.value_mask[:, 0]
    p_loss = ce(logits, batch.policies[:, 0]) * batch.policy_mask[:, 0]
    r_loss = torch.zeros_like(v_loss)
    priority = (support_to_scalar(vlog.detach(), S) - batch.values[:, 0]).abs()
    for k in range(1, K + 1):
        s, rlog = net.dynamics(s, batch.actions[:, k - 1])
        s = scale_gradient(s, 0.5)
        logits, vlog = net.predict(s)
        r_loss = r_loss + ce(rlog, scalar_to_support(batch.rewards[:, k - 1], S)) * batch.reward_mask[:, k - 1] / K
        v_loss = v_loss + ce(vlog, scalar_to_support(batch.values[:, k], S)) * batch.value_mask[:, k] / K
        p_loss = p_loss + ce(logits, batch.policies[:, k]) * batch.policy_mask[:, k] / K
    per = value_loss_weight * v_loss + r_loss + p_loss
    loss = (per * batch.weights).mean()
    info = {"loss": float(loss.detach()), "value_loss": float(v_loss.detach().mean()),
            "reward_loss": float(r_loss.detach().mean()), "policy_loss": float(p_loss.detach().mean()),
            "priority": priority.numpy()}
    return loss, info


