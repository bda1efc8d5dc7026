"""TD-MPC2's losses: TD targets, the model loss over the unrolled horizon and the policy loss."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from recede.models._tdmpc2 import TDMPC2Model

__all__ = ["td_targets", "tdmpc2_losses", "policy_loss", "RunningScale"]


# ------------------------------------------------------------------------------------------------ losses
def td_targets(reward: torch.Tensor, terminated: torch.Tensor, next_value: torch.Tensor,
               discount: float | torch.Tensor) -> torch.Tensor:
    """``r + γ·(1 − terminated)·V(s')``, all ``[...]`` (``discount`` a float, or a tensor broadcast against them:
    a multi-task batch's per-sequence discounts ``[B]``).

    Gymnasium's contract: after ``terminated`` there is no future, so the bootstrap is dropped; a
    ``truncated`` step (time limit) still has one, and its next observation is the real one, so it keeps
    the bootstrap. Truncation therefore never reaches this function.
    """
    return reward + discount * (1.0 - terminated.to(reward.dtype)) * next_value


def _two_random(num_q: int, generator: torch.Generator | None) -> torch.Tensor:
    """Two distinct head indices ``[2]`` out of ``num_q``, chosen at random (only those heads are evaluated)."""
    where = generator.device if generator is not None else "cpu"
    return torch.randperm(num_q, generator=generator, device=where)[:2]


class RunningScale:
    """TD-MPC2's scale of Q in the policy loss: an EMA (rate ``tau``) of the 5–95 percentile range.

    ``tasks=0`` (TD-MPC2's): one scale ``value []`` for every sample. ``tasks=N``: one per task, ``value [N]``;
    :meth:`update` and :meth:`__call__` then take each sample's ``task [B]``, and a task's scale moves only on
    batches that hold that task's samples.
    """

    def __init__(self, tau: float = 0.01, *, tasks: int = 0, device: torch.device | str = "cpu") -> None:
        self.tau = tau
        self.value = torch.ones((tasks,) if tasks else (), device=device)

    @staticmethod
    def _range(x: torch.Tensor) -> torch.Tensor:
        q = torch.quantile(x.detach().reshape(-1).float(), torch.tensor([0.05, 0.95], device=x.device))
        return q[1] - q[0]

    def update(self, x: torch.Tensor, task: torch.Tensor | None = None) -> None:
        """Move the scale towards the percentile range of ``x [B]`` (per task: of each task's entries)."""
        if self.value.ndim == 0:
            self.value.lerp_(self._range(x).to(self.value), self.tau)
            return
        if task is None:
            raise ValueError("RunningScale(tasks=N).update needs each sample's task")
        for i in torch.unique(task).tolist():
            self.value[i].lerp_(self._range(x[task == i]).to(self.value), self.tau)

    def __call__(self, x: torch.Tensor, task: torch.Tensor | None = None) -> torch.Tensor:
        """``x [..., B]`` divided by its scale (per task: by each sample's task's)."""
        v = self.value if self.value.ndim == 0 else self.value[task]
        return x / v.clamp_min(1e-6)


def tdmpc2_losses(model: TDMPC2Model, obs: torch.Tensor, action: torch.Tensor, reward: torch.Tensor,
                  terminated: torch.Tensor, *, discount: float | torch.Tensor, rho: float, consistency_coef: float,
                  reward_coef: float, value_coef: float, termination_coef: float,
                  generator: torch.Generator | None = None, task: torch.Tensor | None = None
                  ) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
    """TD-MPC2's model loss on sequences ``obs [T+1, B, O]``, ``action [T, B, A]``, ``reward``/``terminated [T, B]``.

    A multi-task model takes ``task [B]`` (each sequence's task index) and, usually, ``discount [B]`` (each task's).

    Returns ``(loss, zs, info)``: ``zs [T+1, B, L]`` the unrolled latents (for the policy update); ``info``
    holds the detached loss terms and ``td_targets [T, B]``.
    Terms, each weighted ``ρ^t`` and averaged over the horizon: latent consistency (MSE of the unrolled
    latent against the encoded next observation), reward cross-entropy, and every Q head's cross-entropy
    against ``r + γ(1 − terminated)·min(two random target Qs)(z', π(z'))``.
    """
    T = action.shape[0]
    with torch.no_grad():
        next_z = model.encode(obs[1:], task)
        next_a = model.policy(next_z, generator, task)
        q1, q2 = model.q_values(next_z, next_a, target=True, heads=_two_random(model.config.num_q, generator),
                                task=task)
        targets = td_targets(reward, terminated, torch.minimum(q1, q2), discount)
    w = rho ** torch.arange(T, device=obs.device, dtype=torch.float32)  # [T]
    z = model.encode(obs[0], task)
    zs = [z]
    consistency = obs.new_zeros(())
    for t in range(T):
        z = model.step(z, action[t], task)
        consistency = consistency + F.mse_loss(z, next_z[t]) * w[t]
        zs.append(z)
    zs_t = torch.stack(zs)  # [T+1, B, L]
    reward_ce = model.two_hot.cross_entropy(model.reward_logits(zs_t[:-1], action, task), reward)  # [T, B]
    value_ce = model.two_hot.cross_entropy(model.q_logits(zs_t[:-1], action, task=task),
                                           targets.unsqueeze(0).expand(model.config.num_q, -1, -1))  # [Q, T, B]
    reward_loss = (reward_ce.mean(1) * w).sum() / T
    value_loss = (value_ce.mean((0, 2)) * w).sum() / T  # mean over heads = TD-MPC2's sum / num_q
    consistency = consistency / T
    loss = consistency_coef * consistency + reward_coef * reward_loss + value_coef * value_loss
    info = {"consistency_loss": consistency.detach(), "reward_loss": reward_loss.detach(),
            "value_loss": value_loss.detach(), "td_targets": targets}
    if model.config.episodic:
        term = F.binary_cross_entropy_with_logits(model.termination_logits(zs_t[1:], task), terminated.float(),
                                                  reduction="none")  # [T, B]
        term_loss = (term.mean(1) * w).sum() / T
        loss = loss + termination_coef * term_loss
        info["termination_loss"] = term_loss.detach()
    return loss, zs_t, info


def policy_loss(model: TDMPC2Model, zs: torch.Tensor, scale: RunningScale, *, rho: float, entropy_coef: float,
                generator: torch.Generator | None = None, task: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """TD-MPC2's policy loss on detached latents ``zs [T+1, B, L]``: maximise scaled Q + entropy, ``ρ^t``-weighted.

    ``Q`` is the mean of two random heads at a reparameterised sample; its scale is the running 5–95
    percentile range (updated here; one per task if ``scale`` has them), so the entropy weight means the same
    on every task.

    A multi-task model takes ``task [B]``. With an action mask, the log-probability covers each task's own dims
    and its entropy term is weighted by ``A_task / A``: between tasks in the ratio of their action counts, as
    TD-MPC2 scales it, and by 1 for the largest embodiment (the one-task loss). TD-MPC2 multiplies by ``A_task``
    itself, one-task runs included; recede's one-task loss never had that factor, so the ratio keeps it unchanged.
    """
    _, a, log_prob = model.pi(zs, generator, task)
    share = model.task_action_share(task)  # [B] or None
    weighted = log_prob if share is None else log_prob * share
    q1, q2 = model.q_values(zs, a, heads=_two_random(model.config.num_q, generator), task=task)
    q = (q1 + q2) / 2  # [T+1, B]
    scale.update(q[0], task)
    q = scale(q, task)
    w = rho ** torch.arange(zs.shape[0], device=zs.device, dtype=torch.float32)
    loss = ((entropy_coef * weighted - q).mean(1) * w).mean()
    return loss, {"pi_loss": loss.detach(), "pi_entropy": -log_prob.detach().mean(),
                  "q_scale": scale.value.detach().mean()}


