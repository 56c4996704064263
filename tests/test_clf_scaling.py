"""Self-scaled CLF rewards (``eta_max``): they pay at ordinary early-training errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchref.clf import CLFObjective, ObjectiveConfig, reward_scales, scaled_clf_config
from torchref.exceptions import ConfigError


def _errors(dim: int, rotation: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """0.1 m on the first position coordinate, 0.2 rad on an angle (the rotation's first
    coordinate, or a second joint), 0.5 m/s on the second coordinate's rate."""
    e, ed = torch.zeros(1, dim, dtype=torch.float64), torch.zeros(1, dim, dtype=torch.float64)
    e[0, 0] = 0.1
    e[0, 3 if rotation else 1] = 0.2
    ed[0, 1] = 0.5
    return e, ed


@pytest.mark.parametrize("name", ["pelvis", "swing_foot", "joints"])
def test_r_v_pays_at_ordinary_errors(name):
    cfg = scaled_clf_config().objectives()[name]
    obj = CLFObjective(cfg, dtype=torch.float64)
    # Per coordinate Q = diag(100, 10), R = 0.05: p12 = sqrt(100 * 0.05) = 2.2361,
    # p22 = sqrt(0.05 * (10 + 2 * 2.2361)) = 0.8507, p11 = 2.2361 * 0.8507 / 0.05 = 38.042.
    assert np.allclose(np.diag(obj.P)[:2], [38.0423, 38.0423], atol=1e-3)
    assert np.isclose(obj.P[0, cfg.dim], 2.2361, atol=1e-4)
    assert np.isclose(obj.P[cfg.dim, cfg.dim], 0.8507, atol=1e-4)
    # lambda_max(P) = (p11 + p22)/2 + sqrt(((p11 - p22)/2)^2 + p12^2) = 38.178;
    # sigma1^2 = 38.178 * 0.25^2 = 2.3861; sigma2^2 = 2 * 38.178 * 0.25 * 0.3 + 2.3861 = 8.1124.
    assert obj.sigma1_sq == pytest.approx(2.3860, abs=1e-3)
    assert obj.sigma2_sq == pytest.approx(8.1124, abs=1e-3)
    e, ed = _errors(cfg.dim, rotation=name != "joints")
    V = obj.value(e, ed)
    # Pelvis / swing: V = 38.042 (0.1^2 + 0.2^2) + 0.8507 * 0.5^2 = 1.9021 + 0.2127 = 2.1148,
    # r_V = exp(-2.1148 / 2.3861) = 0.412. Joints: 0.1 rad on joint 0, 0.2 rad and 0.5 rad/s
    # on joint 1 (error and rate on one coordinate add the cross term 2 p12 e e_dot):
    # 0.3804 + 1.5217 + 2 * 2.2361 * 0.2 * 0.5 + 0.2127 = 2.5620, r_V = exp(-1.0737) = 0.342.
    expected = 2.1148 if name != "joints" else 2.5620
    assert V.item() == pytest.approx(expected, abs=1e-3)
    r_v = torch.exp(-V / obj.sigma1_sq).item()
    assert 0.05 <= r_v <= 0.6


def test_each_error_alone_pays_more_and_zero_error_pays_one():
    obj = CLFObjective(scaled_clf_config().pelvis, dtype=torch.float64)
    outputs_zero = torch.zeros(1, 6, dtype=torch.float64)
    assert obj.value(outputs_zero, outputs_zero).item() == 0.0
    e, ed = _errors(6, rotation=True)
    both = obj.value(e, ed)
    assert obj.value(e, torch.zeros_like(ed)) < both
    assert obj.value(torch.zeros_like(e), ed) < both


def test_explicit_sigmas_are_kept_without_eta_max():
    cfg = ObjectiveConfig(dim=2, sigma1=3.0, sigma2=5.0)
    assert reward_scales(cfg, np.eye(4)) == (9.0, 25.0)


def test_eta_max_validated():
    with pytest.raises(ConfigError):
        ObjectiveConfig(dim=2, eta_max=0.0)
    with pytest.raises(ConfigError):
        ObjectiveConfig(dim=2, eta_max=0.2, eta_dot_max=-1.0)
