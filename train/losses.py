"""The ViTac-Tracing training loss: centre-weighted L1 + KL + completion MSE (paper eqs. 2–11).

With ``m_{b,j} = 1`` where chunk step ``j`` of sample ``b`` lies inside the episode
(``0`` where the chunk runs past the end) and ``D`` the action size:

- centre loss (eqs. 4–5): ``L_center = Σ_{b,j,d} m·w·|â − a| / (D·Σ_{b,j} m)``, with ``w`` the
  centre weight of step ``j`` (``w = 1`` everywhere for "w/o Center Loss", which is then
  eq. 2's masked L1). Normalised by the number of *valid elements*, not by ``Σ w``, so
  an off-centre step really counts less.
- KL regulariser (eq. 3), towards ``N(0, I)``, summed over the latent, mean over the batch
  (ACT): ``L_KL = mean_b Σ_i −½ (1 + log σ² − μ² − σ²)``.
- task loss (eq. 10): ``L_task = Σ_{b,j} n·(Î − I)² / Σ_{b,j} n``, ``n = 1`` (or ``m`` with
  ``mask_task_padding``).
- total (eq. 11): ``L = L_center + λ_reg·L_KL + λ_task·L_task``.
"""
from __future__ import annotations

from typing import NamedTuple

import torch

from vitac.train.configuration import LossConfig
from vitac.train.model import PolicyPrediction

__all__ = ["LossTerms", "centre_loss", "kl_divergence", "policy_loss", "task_loss"]


class LossTerms(NamedTuple):
    """The total and every term (scalars); absent terms are zero tensors.

    ``l1`` is the unweighted masked L1 (eq. 2), logged even when the centre loss is on.
    """

    total: torch.Tensor
    center: torch.Tensor
    kl: torch.Tensor
    task: torch.Tensor
    l1: torch.Tensor

    def as_floats(self) -> dict[str, float]:
        return {k: float(v.detach()) for k, v in self._asdict().items()}


def centre_loss(actions_hat: torch.Tensor, actions: torch.Tensor, action_is_pad: torch.Tensor,
                centre_weight: torch.Tensor | None) -> torch.Tensor:
    """Centre-weighted, padding-masked L1 (eq. 5; ``centre_weight=None`` gives eq. 2).

    Args:
        actions_hat, actions: (B, k, D).
        action_is_pad: (B, k) bool, True past the episode end.
        centre_weight: (B, k) in (0, 1], or None for weight 1.
    """
    valid = (~action_is_pad).to(actions_hat.dtype)  # (B, k)
    weight = valid if centre_weight is None else valid * centre_weight.to(actions_hat.dtype)
    per_step = (actions_hat - actions).abs().sum(-1)  # (B, k)
    n_valid = valid.sum().clamp_min(1.0) * actions_hat.shape[-1]
    return (per_step * weight).sum() / n_valid


def kl_divergence(mu: torch.Tensor, log_sigma_x2: torch.Tensor) -> torch.Tensor:
    """``KL(N(μ, σ²) || N(0, I))`` summed over the latent, mean over the batch (eq. 3)."""
    return (-0.5 * (1 + log_sigma_x2 - mu.pow(2) - log_sigma_x2.exp())).sum(-1).mean()


def task_loss(completion_hat: torch.Tensor, completion: torch.Tensor,
              mask: torch.Tensor | None = None) -> torch.Tensor:
    """MSE between predicted and labelled completion over the chunk (eq. 10).

    Args:
        completion_hat, completion: (B, k).
        mask: (B, k) bool, True where the step counts (None = all).
    """
    err = (completion_hat - completion.to(completion_hat.dtype)).pow(2)
    if mask is None:
        return err.mean()
    m = mask.to(err.dtype)
    return (err * m).sum() / m.sum().clamp_min(1.0)


def policy_loss(prediction: PolicyPrediction, actions: torch.Tensor, action_is_pad: torch.Tensor,
                centre_weight: torch.Tensor, completion: torch.Tensor, config: LossConfig) -> LossTerms:
    """The total loss of eq. 11 and its terms, for one batch (all tensors on one device).

    Args:
        prediction: the model's training output.
        actions: (B, k, D) normalised target actions; action_is_pad (B, k) bool.
        centre_weight: (B, k) centre weights ``w`` of the chunk's steps.
        completion: (B, k) labelled completion ``I`` (padded with the episode's last value).
        config: the λ weights and switches.
    """
    a_hat = prediction.actions_hat.float()
    zero = a_hat.new_zeros(())
    center = centre_loss(a_hat, actions, action_is_pad, centre_weight if config.use_centre_loss else None)
    l1 = center if not config.use_centre_loss else centre_loss(a_hat.detach(), actions, action_is_pad, None)
    kl = zero
    if prediction.mu is not None:
        kl = kl_divergence(prediction.mu.float(), prediction.log_sigma_x2.float())
    task = zero
    if prediction.completion_hat is not None:
        task = task_loss(prediction.completion_hat.float(), completion,
                         ~action_is_pad if config.mask_task_padding else None)
    total = center + config.lambda_reg * kl + config.lambda_task * task
    return LossTerms(total, center, kl, task, l1.detach())
