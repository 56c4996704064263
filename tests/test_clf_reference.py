"""CLF objectives of the G1 from the LIP reference: a robot placed on the reference has ~0 error."""

from __future__ import annotations

import math

import pytest
import torch

from torchref import clf
from torchref.g1_outputs import g1_objective_outputs
from torchref.gait import GaitState
from torchref.ik import IKConfig, reference_state
from torchref.kinematics import G1Kinematics
from torchref.reference import ReferenceConfig, flat_reference


@pytest.fixture(scope="module")
def setup():
    torch.manual_seed(1)
    kin = G1Kinematics(dtype=torch.float64)
    cfg = ReferenceConfig()
    B = 64
    d = torch.float64
    gait = GaitState.standing(
        B,
        cfg,
        base_xy_w=torch.randn(B, 2, dtype=d),
        base_yaw_w=(torch.rand(B, dtype=d) * 2 - 1) * math.pi,
        stance_left=torch.rand(B) < 0.5,
        phase_time=torch.rand(B, dtype=d) * cfg.T * 0.999,
        ground_z_w=torch.rand(B, dtype=d) * 0.3,
        dtype=d,
    )
    lo = torch.tensor([-0.3, -0.2, -0.5], dtype=d)
    hi = torch.tensor([0.6, 0.2, 0.5], dtype=d)
    cmd = lo + (hi - lo) * torch.rand(B, 3, dtype=d)
    ref = flat_reference(cmd, gait, cfg, check=True)
    qpos, qvel, ok = reference_state(kin, ref, IKConfig(seeds=2))
    return kin, ref, qpos, qvel, ok


def test_robot_on_the_reference_has_zero_clf_error(setup):
    kin, ref, qpos, qvel, ok = setup
    assert ok.all()
    outs = g1_objective_outputs(ref, kin, qpos, qvel)
    reward = clf.G1CLFReward(dtype=torch.float64)
    V_prev = {k: torch.zeros(qpos.shape[0], dtype=torch.float64) for k in outs}
    terms = reward.terms(outs, V_prev, torch.ones(qpos.shape[0], dtype=torch.bool))
    for name, t in terms.items():
        e, ed = clf.output_errors(outs[name])
        assert e.abs().max() < 1e-6 and ed.abs().max() < 1e-6, name  # IK tolerance ~1e-12 here
        assert t.V.max() < 1e-6, name
        torch.testing.assert_close(t.r_v, torch.ones_like(t.r_v), atol=1e-6, rtol=0)


def test_offsets_show_up_in_the_right_objective(setup):
    kin, ref, qpos, qvel, _ = setup
    reward = clf.G1CLFReward(dtype=torch.float64)
    q2 = qpos.clone()
    q2[:, 0] += 0.02  # pelvis 2 cm forward in x (world)
    outs = g1_objective_outputs(ref, kin, q2, qvel)
    e, _ = clf.output_errors(outs["pelvis"])
    torch.testing.assert_close(e[:, 0], torch.full_like(e[:, 0], 0.02), atol=1e-6, rtol=0)
    # moving the pelvis drags the swing foot with it (its joints are unchanged)
    e_sw, _ = clf.output_errors(outs["swing_foot"])
    torch.testing.assert_close(e_sw[:, 0], torch.full_like(e_sw[:, 0], 0.02), atol=1e-6, rtol=0)
    e_j, _ = clf.output_errors(outs["joints"])
    assert e_j.abs().max() < 1e-9
    # an elbow offset only affects the joint objective
    q3 = qpos.clone()
    q3[:, 7 + 18] += 0.1  # left_elbow_joint
    outs = g1_objective_outputs(ref, kin, q3, qvel)
    e_j, _ = clf.output_errors(outs["joints"])
    assert torch.allclose(e_j[:, 18 - 12], torch.full_like(e_j[:, 0], 0.1), atol=1e-9)
    V = reward.objectives["joints"].value(*clf.output_errors(outs["joints"]))
    assert torch.all(V > 0)


def test_com_convention_uses_the_whole_body_com(setup):
    kin, ref, qpos, qvel, _ = setup
    outs = g1_objective_outputs(ref, kin, qpos, qvel, pelvis_position="com")
    torch.testing.assert_close(outs["pelvis"][0].y, kin.com(qpos))
    torch.testing.assert_close(outs["pelvis"][0].y_dot, kin.com_velocity(qpos, qvel))


def test_checked_clf_path_names_a_nan_instead_of_returning_a_nan_reward(setup):
    from torchref.exceptions import NonFiniteError

    kin, ref, qpos, qvel, _ = setup
    reward = clf.G1CLFReward(clf.scaled_clf_config(), dtype=torch.float64)
    outs = g1_objective_outputs(ref, kin, qpos, qvel, check=True)
    B = qpos.shape[0]
    V_prev = {n: torch.zeros(B, dtype=torch.float64) for n in reward.objectives}
    has_prev = torch.ones(B, dtype=torch.bool)
    terms = reward.terms(outs, V_prev, has_prev, check=True)
    assert all(torch.isfinite(t.r).all() for t in terms.values())
    bad_q = qpos.clone()
    bad_q[5, 10] = float("nan")
    with pytest.raises(NonFiniteError, match="qpos"):
        g1_objective_outputs(ref, kin, bad_q, qvel, check=True)
    bad_v = qvel.clone()
    bad_v[0, 0] = float("nan")
    with pytest.raises(NonFiniteError, match="qvel"):
        g1_objective_outputs(ref, kin, qpos, bad_v, check=True)
    V_prev["pelvis"] = V_prev["pelvis"].clone()
    V_prev["pelvis"][3] = float("nan")
    with pytest.raises(NonFiniteError, match="V_prev\\['pelvis'\\]"):
        reward.terms(outs, V_prev, has_prev, check=True)


def test_checked_clf_path_refuses_finite_values_that_overflow(setup):
    """Fuzz finds: a float32 joint angle of 3.4e38 gave V = NaN (inf * 0 in the cross term) and
    a NaN reward; a V_prev of -3e38 gave V_dot = inf; a pelvis 3e37 m out gave an inf CoM
    output. The checked path now raises RangeErrors naming the objective or output."""
    from torchref.exceptions import RangeError

    kin64, ref64, qpos64, qvel64, _ = setup
    kin = G1Kinematics()  # float32, the training dtype
    reward = clf.G1CLFReward(clf.scaled_clf_config())
    ref = type(ref64)(**{k: (v.float() if v.is_floating_point() else v)[:2]
                         for k, v in vars(ref64).items()})  # fmt: skip
    qpos, qvel = qpos64[:2].float(), qvel64[:2].float()
    V_prev = {n: torch.zeros(2) for n in reward.objectives}
    has_prev = torch.ones(2, dtype=torch.bool)
    terms = reward.terms(g1_objective_outputs(ref, kin, qpos, qvel, check=True), V_prev,
                         has_prev, check=True)  # fmt: skip
    assert all(torch.isfinite(t.r).all() for t in terms.values())

    big_joint = qpos.clone()
    big_joint[0, 19] = 3.4e38
    outs = g1_objective_outputs(ref, kin, big_joint, qvel, check=True)
    with pytest.raises(RangeError, match="V of objective 'joints' overflows"):
        reward.terms(outs, V_prev, has_prev, check=True)
    far_prev = dict(V_prev, pelvis=torch.tensor([0.0, -3e38]))
    outs = g1_objective_outputs(ref, kin, qpos, qvel, check=True)
    with pytest.raises(RangeError, match="V_dot of objective 'pelvis'.*V_prev\\['pelvis'\\]"):
        reward.terms(outs, far_prev, has_prev, check=True)
    far = qpos.clone()
    far[1, 1] = 3e37
    with pytest.raises(RangeError, match="overflows torch.float32 for qpos and qvel"):
        g1_objective_outputs(ref, kin, far, qvel, pelvis_position="com", check=True)
