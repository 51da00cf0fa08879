"""Loss terms of eqs. 2–11 against hand-computed values on tiny tensors."""
from __future__ import annotations

import math

import pytest
import torch

from vitac.train.configuration import LossConfig
from vitac.train.losses import centre_loss, kl_divergence, policy_loss, task_loss
from vitac.train.model import PolicyPrediction


def _tiny():
    # B = 1, k = 3, D = 2; errors |â - a| per step: [1+2, 3+4, 5+6] = [3, 7, 11]
    a = torch.zeros(1, 3, 2)
    a_hat = torch.tensor([[[1.0, -2.0], [3.0, 4.0], [-5.0, 6.0]]])
    return a_hat, a


def test_centre_loss_weights_each_step_by_hand_value():
    """L_center = Σ w·|â-a| / (D·n_valid): (0.5·3 + 1·7 + 0.25·11) / (2·3)."""
    a_hat, a = _tiny()
    w = torch.tensor([[0.5, 1.0, 0.25]])
    pad = torch.zeros(1, 3, dtype=torch.bool)
    got = centre_loss(a_hat, a, pad, w)
    assert got.item() == pytest.approx((0.5 * 3 + 7 + 0.25 * 11) / 6)


def test_centre_loss_masks_padding_and_normalises_by_valid_elements():
    """Padded steps contribute nothing and are not counted: (3 + 7) / (2·2)."""
    a_hat, a = _tiny()
    pad = torch.tensor([[False, False, True]])
    assert centre_loss(a_hat, a, pad, None).item() == pytest.approx(10 / 4)
    a_hat2 = a_hat.clone()
    a_hat2[0, 2] = 1000.0  # a huge error on the padded step changes nothing
    assert centre_loss(a_hat2, a, pad, None).item() == pytest.approx(10 / 4)


def test_plain_l1_is_centre_loss_with_unit_weight():
    """Without centre weights the loss is eq. 2's masked mean absolute error."""
    a_hat, a = _tiny()
    pad = torch.zeros(1, 3, dtype=torch.bool)
    assert centre_loss(a_hat, a, pad, None).item() == pytest.approx(21 / 6)
    assert centre_loss(a_hat, a, pad, torch.ones(1, 3)).item() == pytest.approx(21 / 6)


def test_kl_matches_closed_form():
    """KL(N(μ,σ²)||N(0,1)) = ½ Σ (μ² + σ² - 1 - log σ²), mean over the batch."""
    mu = torch.tensor([[1.0, 0.0], [0.0, 0.0]])
    logvar = torch.tensor([[0.0, math.log(2.0)], [0.0, 0.0]])
    expected_0 = 0.5 * (1.0 + 0.0) + 0.5 * (2.0 - 1.0 - math.log(2.0))
    assert kl_divergence(mu, logvar).item() == pytest.approx(expected_0 / 2)
    assert kl_divergence(torch.zeros(3, 4), torch.zeros(3, 4)).item() == 0.0


def test_task_loss_is_mse_and_masks():
    """L_task = mean (Î - I)²; with a mask only the kept steps count."""
    c_hat = torch.tensor([[0.5, 1.0, 0.0]])
    c = torch.tensor([[0.0, 1.0, 1.0]])
    assert task_loss(c_hat, c).item() == pytest.approx((0.25 + 0 + 1) / 3)
    mask = torch.tensor([[True, True, False]])
    assert task_loss(c_hat, c, mask).item() == pytest.approx(0.25 / 2)


def test_total_is_weighted_sum_of_terms():
    """L = L_center + λ_reg·L_KL + λ_task·L_task (eq. 11) with the configured λ."""
    a_hat, a = _tiny()
    pad = torch.zeros(1, 3, dtype=torch.bool)
    w = torch.tensor([[0.5, 1.0, 0.25]])
    mu, logvar = torch.tensor([[1.0]]), torch.tensor([[0.0]])
    c_hat, c = torch.tensor([[0.5, 0.5, 0.5]]), torch.tensor([[0.0, 0.5, 1.0]])
    cfg = LossConfig(lambda_reg=3.0, lambda_task=7.0)
    terms = policy_loss(PolicyPrediction(a_hat, c_hat, mu, logvar), a, pad, w, c, cfg)
    center = (0.5 * 3 + 7 + 0.25 * 11) / 6
    assert terms.center.item() == pytest.approx(center)
    assert terms.kl.item() == pytest.approx(0.5)
    assert terms.task.item() == pytest.approx(0.5 / 3)
    assert terms.total.item() == pytest.approx(center + 3.0 * 0.5 + 7.0 * 0.5 / 3)
    assert terms.l1.item() == pytest.approx(21 / 6)


def test_no_centre_loss_switch_ignores_weights():
    """use_centre_loss=False makes the action term the plain masked L1 whatever the weights."""
    a_hat, a = _tiny()
    pad = torch.zeros(1, 3, dtype=torch.bool)
    pred = PolicyPrediction(a_hat, None, None, None)
    terms = policy_loss(pred, a, pad, torch.tensor([[0.01, 0.01, 0.01]]), torch.zeros(1, 3),
                        LossConfig(use_centre_loss=False))
    assert terms.center.item() == pytest.approx(21 / 6)


def test_absent_head_and_cvae_give_zero_terms():
    """Without completion head and CVAE, task and KL terms are zero and the total is the centre loss."""
    a_hat, a = _tiny()
    pad = torch.zeros(1, 3, dtype=torch.bool)
    terms = policy_loss(PolicyPrediction(a_hat, None, None, None), a, pad, torch.ones(1, 3), torch.zeros(1, 3),
                        LossConfig())
    assert terms.task.item() == 0.0 and terms.kl.item() == 0.0
    assert terms.total.item() == pytest.approx(terms.center.item())


def test_task_padding_counts_by_default():
    """Chunk steps past the end stay in L_task unless mask_task_padding (the 'done' signal is learnt)."""
    a_hat, a = _tiny()
    pad = torch.tensor([[False, True, True]])
    c_hat, c = torch.tensor([[1.0, 0.0, 0.0]]), torch.tensor([[1.0, 1.0, 1.0]])
    pred = PolicyPrediction(a_hat, c_hat, None, None)
    on = policy_loss(pred, a, pad, torch.ones(1, 3), c, LossConfig())
    off = policy_loss(pred, a, pad, torch.ones(1, 3), c, LossConfig(mask_task_padding=True))
    assert on.task.item() == pytest.approx(2 / 3)
    assert off.task.item() == 0.0
