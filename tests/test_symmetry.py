"""Left/right mirror of the G1 (training/symmetry.py): involution, joint signs proved on the
MuJoCo model, gait phase, and rsl-rl-lib 5.5.1's augmentation contract (down to one PPO update).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import mujoco
import numpy as np
import pytest
import torch
from tensordict import TensorDict

from torchref.exceptions import ConfigError, ShapeError
from torchref.robots import g1
from torchref.robots.g1_scene import build_model, model_info
from training import symmetry as sym

LEGS = list(g1.JOINT_NAMES[:12])

POLICY_LAYOUT = [
    {"name": "base_ang_vel_b", "size": 3, "mirror": "axial"},
    {"name": "projected_gravity_b", "size": 3, "mirror": "polar"},
    {"name": "joint_pos_minus_default", "size": 12, "mirror": "joints"},
    {"name": "joint_vel", "size": 12, "mirror": "joints"},
    {"name": "last_action", "size": 12, "mirror": "joints"},
    {"name": "command_vx_vy_wz", "size": 3, "mirror": "command"},
    {"name": "gait_phase_sin_cos", "size": 2, "mirror": "phase"},
]
CRITIC_LAYOUT = POLICY_LAYOUT + [
    {"name": "base_lin_vel_b", "size": 3, "mirror": "polar"},
    {"name": "base_height", "size": 1, "mirror": "none"},
    {"name": "ref_com_yaw_frame", "size": 3, "mirror": "polar"},
    {"name": "ref_swing_yaw_frame", "size": 3, "mirror": "polar"},
    {"name": "swing_sole_yaw_frame", "size": 3, "mirror": "polar"},
    {"name": "yaw_error", "size": 1, "mirror": "negate"},
    {"name": "ref_arm_pitch", "size": 2, "mirror": "swap"},
    {"name": "shoulder_pitch_pos", "size": 2, "mirror": "swap"},
    {"name": "desired_contact", "size": 2, "mirror": "swap"},
    {"name": "foot_contact", "size": 2, "mirror": "swap"},
    {"name": "stance_sole_yaw_frame", "size": 3, "mirror": "polar"},
    {"name": "height_scan", "size": 121, "mirror": "scan:11,11"},
]
D_P = sum(e["size"] for e in POLICY_LAYOUT)
D_C = sum(e["size"] for e in CRITIC_LAYOUT)


def _mirror_name(name: str) -> str:
    # Independent of training.symmetry on purpose.
    return name.replace("left_", "@").replace("right_", "left_").replace("@", "right_")


# --- 1. involution and kinds ----------------------------------------------------------------


@pytest.mark.parametrize("layout", [POLICY_LAYOUT, CRITIC_LAYOUT], ids=["policy", "critic"])
def test_mirror_twice_is_identity(layout):
    m = sym.LayoutMirror(layout, LEGS)
    x = torch.randn(4, 5, m.dim, generator=torch.Generator().manual_seed(0))
    y = m(x)
    assert y.shape == x.shape and not torch.equal(y, x)
    torch.testing.assert_close(m(y), x, rtol=0, atol=0)
    assert m.perm.dtype == torch.long and m.sign.dtype == torch.float32
    assert m.perm.shape == m.sign.shape == (m.dim,)


@pytest.mark.parametrize(
    ("kind", "x", "want"),
    [
        ("polar", [1.0, 2.0, 3.0], [1.0, -2.0, 3.0]),
        ("axial", [1.0, 2.0, 3.0], [-1.0, 2.0, -3.0]),
        ("command", [1.0, 2.0, 3.0], [1.0, -2.0, -3.0]),
        ("phase", [0.6, 0.8], [-0.6, -0.8]),
        ("none", [1.0, 2.0], [1.0, 2.0]),
        ("negate", [1.0, -2.0], [-1.0, 2.0]),
        ("swap", [1.0, 2.0], [2.0, 1.0]),
        ("scan:2,3", [0.0, 1.0, 2.0, 3.0, 4.0, 5.0], [2.0, 1.0, 0.0, 5.0, 4.0, 3.0]),
        ("image:1,2", [0.0, 1.0, 2.0, 3.0], [1.0, 0.0, 3.0, 2.0]),  # 2 channels of 1 x 2
    ],
)
def test_each_kind(kind, x, want):
    m = sym.LayoutMirror([{"name": "t", "size": len(x), "mirror": kind, "scale": 2.0}])
    xt = torch.tensor(x, dtype=torch.float64)
    torch.testing.assert_close(m(xt), torch.tensor(want, dtype=torch.float64))
    torch.testing.assert_close(m(m(xt)), xt)


def test_scan_flips_lateral_axis_of_env_grid():
    # The env's scan grid (torchref.terrain.scan.grid_points_b): mirrored points are the
    # (x, -y) images of the originals.
    from torchref.terrain.scan import grid_points_b

    pts = grid_points_b((11, 11), 0.1, "cpu", torch.float64)  # (121, 2)
    m = sym.LayoutMirror([{"name": "scan", "size": 121, "mirror": "scan:11,11"}])
    flipped = pts[m.perm]
    torch.testing.assert_close(flipped, pts * torch.tensor([1.0, -1.0], dtype=torch.float64))


def test_layout_errors():
    with pytest.raises(ConfigError, match="unknown mirror kind"):
        sym.LayoutMirror([{"name": "a", "size": 3, "mirror": "chiral"}])
    with pytest.raises(ConfigError, match="needs size 3"):
        sym.LayoutMirror([{"name": "a", "size": 2, "mirror": "polar"}])
    with pytest.raises(ConfigError, match="joint names"):
        sym.LayoutMirror([{"name": "q", "size": 11, "mirror": "joints"}], LEGS)
    with pytest.raises(ConfigError, match="scan"):
        sym.LayoutMirror([{"name": "s", "size": 120, "mirror": "scan:11,11"}])
    with pytest.raises(ConfigError, match="bad grid"):
        sym.LayoutMirror([{"name": "s", "size": 4, "mirror": "scan:2x2"}])
    with pytest.raises(ConfigError, match="lacks key"):
        sym.LayoutMirror([{"name": "a", "size": 3}])
    m = sym.LayoutMirror(POLICY_LAYOUT, LEGS)
    with pytest.raises(ShapeError, match=str(D_P)):
        m(torch.zeros(2, D_P + 1))


def test_dtype_batch_shapes_and_to():
    m = sym.LayoutMirror(POLICY_LAYOUT, LEGS)
    x = torch.randn(D_P, dtype=torch.float64)
    assert m(x).dtype == torch.float64
    torch.testing.assert_close(m(x[None, None])[0, 0], m(x))
    assert m.to("cpu") is m and m(x).device == x.device


# --- 2. joint mirror --------------------------------------------------------------------------


def test_joint_mirror_all_29():
    names = list(g1.JOINT_NAMES)
    perm, sign = sym.joint_mirror(names)
    i = names.index
    assert perm[i("left_hip_pitch_joint")] == i("right_hip_pitch_joint")
    assert perm[i("right_hip_pitch_joint")] == i("left_hip_pitch_joint")
    assert sign[i("left_hip_pitch_joint")] == 1.0
    for j in ("left_hip_roll_joint", "left_hip_yaw_joint", "right_hip_roll_joint"):
        assert sign[i(j)] == -1.0
    assert (perm[i("waist_yaw_joint")], sign[i("waist_yaw_joint")]) == (i("waist_yaw_joint"), -1)
    assert (perm[i("waist_roll_joint")], sign[i("waist_roll_joint")]) == (i("waist_roll_joint"), -1)
    assert (perm[i("waist_pitch_joint")], sign[i("waist_pitch_joint")]) == (
        i("waist_pitch_joint"),
        1,
    )
    for j in ("left_knee_joint", "left_elbow_joint", "left_wrist_pitch_joint"):
        assert sign[i(j)] == 1.0
    for j in ("left_shoulder_roll_joint", "left_wrist_roll_joint", "left_wrist_yaw_joint"):
        assert sign[i(j)] == -1.0


def test_joint_mirror_legs_and_subset_order():
    perm, sign = sym.joint_mirror(LEGS)
    assert perm == list(range(6, 12)) + list(range(6))
    assert sign == [1.0, -1.0, -1.0, 1.0, 1.0, -1.0] * 2
    # A shuffled list maps by name, not by position.
    names = ["right_knee_joint", "waist_yaw_joint", "left_knee_joint"]
    assert sym.joint_mirror(names) == ([2, 1, 0], [1.0, -1.0, 1.0])


def test_joint_mirror_errors():
    with pytest.raises(ConfigError, match="unknown"):
        sym.joint_mirror(["left_hip_pitch_joint", "right_hip_pitch_joint", "tail_joint"])
    with pytest.raises(ConfigError, match="no mirror partner"):
        sym.joint_mirror(LEGS[:11])
    with pytest.raises(ConfigError, match="repeat"):
        sym.joint_mirror(["waist_yaw_joint", "waist_yaw_joint"])


# --- 3. physical check on the MuJoCo model ----------------------------------------------------


@pytest.fixture(scope="module")
def model():
    return build_model()


def _hinge_ids(m) -> list[int]:
    return [m.joint(n).id for n in g1.JOINT_NAMES]


def _fk(m, d, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World body positions and rotations; base at the origin, upright, zero yaw."""
    d.qpos[:] = 0.0
    d.qpos[3] = 1.0
    d.qpos[[m.jnt_qposadr[j] for j in _hinge_ids(m)]] = q
    mujoco.mj_kinematics(m, d)
    return d.xpos.copy(), d.xmat.reshape(-1, 3, 3).copy()


def test_joint_signs_mirror_every_body(model):
    m = model
    # The Menagerie MJCF (from Unitree's URDF) places the shoulders 10 um asymmetrically:
    # left y = 0.10022, right y = -0.10021. Symmetrise a copy so the check below is exact;
    # the arms' positions are off by < 2e-5 m in the raw model (checked at the end).
    raw_left = m.body("left_shoulder_pitch_link").pos.copy()
    raw_right = m.body("right_shoulder_pitch_link").pos.copy()
    np.testing.assert_allclose(raw_right, raw_left * [1, -1, 1], atol=2e-5, rtol=0)
    m.body("right_shoulder_pitch_link").pos[:] = raw_left * [1, -1, 1]
    d = mujoco.MjData(m)
    perm, sign = (np.asarray(v) for v in sym.joint_mirror(g1.JOINT_NAMES))
    lo, hi = m.jnt_range[_hinge_ids(m)].T
    M = np.diag([1.0, -1.0, 1.0])
    rng = np.random.default_rng(0)
    try:
        for _ in range(5):
            q = (lo + hi) / 2 + (rng.random(29) - 0.5) * 0.5 * (hi - lo)
            p, R = _fk(m, d, q)
            pm, Rm = _fk(m, d, sign * q[perm])
            for b in range(1, m.nbody):
                j = m.body(_mirror_name(m.body(b).name)).id
                # Body b of the mirrored pose = reflection of its partner j (positions), and
                # its frame = the reflected frame with the local y axis flipped back (M R M).
                np.testing.assert_allclose(pm[b], M @ p[j], atol=1e-6, rtol=0)
                np.testing.assert_allclose(Rm[b], M @ R[j] @ M, atol=1e-6, rtol=0)
    finally:
        m.body("right_shoulder_pitch_link").pos[:] = raw_right
    p, _ = _fk(m, d, q)
    pm, _ = _fk(m, d, sign * q[perm])
    for b in range(1, m.nbody):
        j = m.body(_mirror_name(m.body(b).name)).id
        np.testing.assert_allclose(pm[b], M @ p[j], atol=2e-5, rtol=0)


def test_model_is_mirror_symmetric_where_actions_need_it(model):
    # Mirrored actions and joint observations are only valid if the default pose, the gains,
    # the torque limits and the ranges are symmetric under the same map.
    info = model_info(model)
    perm, sign = (np.asarray(v) for v in sym.joint_mirror(info.joint_names))
    q0 = info.default_qpos[7:]
    np.testing.assert_allclose(sign * q0[perm], q0, atol=1e-12)
    for arr in (info.kp, info.kd, info.torque_limit):
        np.testing.assert_array_equal(arr[perm], arr)
    lo, hi = info.joint_range.T
    mirrored = np.sort(np.stack([sign * lo[perm], sign * hi[perm]], -1), -1)
    np.testing.assert_allclose(mirrored, info.joint_range, atol=1e-6)


# --- 4. gait phase ----------------------------------------------------------------------------


def test_phase_mirror_swaps_stance_side():
    from torchref.proprio import gait_phase

    T = 0.4
    t = torch.linspace(0.0, T, 41, dtype=torch.float64)[:-1].repeat(2)
    s = torch.arange(80) >= 40
    clock = gait_phase(t, s, T)
    a = 2 * math.pi * (t + T * s.double()) / (2 * T)
    torch.testing.assert_close(clock, torch.stack([a.sin(), a.cos()], -1))
    m = sym.LayoutMirror([{"name": "phase", "size": 2, "mirror": "phase"}])
    torch.testing.assert_close(m(clock), gait_phase(t, ~s, T))


# --- 5/6. rsl-rl ------------------------------------------------------------------------------


def _symmetry() -> sym.G1Symmetry:
    return sym.G1Symmetry({"policy": POLICY_LAYOUT, "critic": CRITIC_LAYOUT}, LEGS)


def _obs(B: int, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {"policy": torch.randn(B, D_P, generator=g), "critic": torch.randn(B, D_C, generator=g)},
        batch_size=[B],
    )


def test_rsl_rl_augmentation_contract():
    from rsl_rl.utils import resolve_callable

    env = SimpleNamespace(symmetry=_symmetry())
    cfg = sym.rsl_rl_symmetry_cfg(True, 0.5)
    func = resolve_callable(cfg["data_augmentation_func"])  # as rsl_rl.extensions.Symmetry
    assert func is sym.g1_data_augmentation
    B = 6
    obs, actions = _obs(B), torch.randn(B, 12)
    # Symmetry.augment_batch: both given.
    obs_aug, act_aug = func(env=env, obs=obs, actions=actions)
    assert obs_aug.batch_size[0] == 2 * B and act_aug.shape == (2 * B, 12)
    for g in ("policy", "critic"):
        torch.testing.assert_close(obs_aug[g][:B], obs[g])
        torch.testing.assert_close(obs_aug[g][B:], env.symmetry.groups[g](obs[g]))
    torch.testing.assert_close(act_aug[:B], actions)
    perm, sign = sym.joint_mirror(LEGS)
    torch.testing.assert_close(act_aug[B:], actions[:, perm] * torch.tensor(sign))
    # Symmetry.compute_loss: obs only, then actions only.
    obs_only, none = func(env=env, obs=obs, actions=None)
    assert none is None and obs_only.batch_size[0] == 2 * B
    none, act_only = func(env=env, obs=None, actions=actions)
    assert none is None and torch.equal(act_only, act_aug)
    # The G1Symmetry object itself is also a valid data_augmentation_func.
    assert torch.equal(env.symmetry(env=env, obs=obs, actions=actions)[1], act_aug)


def test_rsl_rl_errors_and_images():
    s = _symmetry()
    extra = _obs(2).update({"depth": torch.zeros(2, 1, 3, 4)})
    with pytest.raises(ConfigError, match="depth"):
        s.augment(obs=extra)
    with pytest.raises(ConfigError, match="env.symmetry"):
        sym.g1_data_augmentation(env=SimpleNamespace(), obs=_obs(2))
    bad = TensorDict({"policy": torch.zeros(2, D_P + 1)}, batch_size=[2])
    with pytest.raises(ShapeError, match="policy"):
        s.augment(obs=bad)
    # A depth image group mirrors by a column flip and keeps its shape.
    img = sym.G1Symmetry({"depth": [{"name": "d", "size": 12, "mirror": "image:3,4"}]}, LEGS)
    x = torch.randn(2, 1, 3, 4)
    out, _ = img.augment(obs=TensorDict({"depth": x}, batch_size=[2]))
    torch.testing.assert_close(out["depth"][2:], x.flip(-1))


def test_rsl_rl_symmetry_cfg():
    assert sym.rsl_rl_symmetry_cfg(False) is None
    cfg = sym.rsl_rl_symmetry_cfg(True)
    assert cfg == {
        "use_data_augmentation": True,
        "use_mirror_loss": False,
        "mirror_loss_coeff": 0.0,
        "data_augmentation_func": "training.symmetry:g1_data_augmentation",
    }
    assert sym.rsl_rl_symmetry_cfg(True, 0.2)["use_mirror_loss"] is True
    with pytest.raises(ConfigError):
        sym.rsl_rl_symmetry_cfg(True, -1.0)


def test_ppo_update_with_symmetry():
    # One real rsl-rl PPO update with augmentation and the mirror loss, tiny MLPs, fake rollout.
    from rsl_rl.algorithms import PPO

    torch.manual_seed(0)
    E, steps = 8, 4
    obs = _obs(E)
    env = SimpleNamespace(num_envs=E, num_actions=12, symmetry=_symmetry())
    mlp = {"class_name": "MLPModel", "hidden_dims": [16], "activation": "elu"}
    train_cfg = {
        "algorithm": {
            "class_name": "PPO",
            "num_learning_epochs": 1,
            "num_mini_batches": 2,
            "symmetry_cfg": sym.rsl_rl_symmetry_cfg(True, 0.1),
        },
        "actor": {**mlp, "distribution_cfg": {"class_name": "GaussianDistribution"}},
        "critic": dict(mlp),
        "obs_groups": {"actor": ["policy"], "critic": ["critic"]},
        "num_steps_per_env": steps,
        "multi_gpu": None,
    }
    alg = PPO.construct_algorithm(obs, env, train_cfg, "cpu")
    assert alg.symmetry is not None and alg.symmetry.env is env
    for k in range(steps):
        alg.act(obs)
        alg.process_env_step(_obs(E, k + 1), torch.randn(E), torch.zeros(E, dtype=torch.long), {})
        obs = _obs(E, k + 1)
    alg.compute_returns(obs)
    losses = alg.update()
    assert math.isfinite(losses["symmetry"]) and losses["symmetry"] > 0
    assert all(math.isfinite(v) for v in losses.values())


def test_mirror_loss_reaches_the_rsl_rl_config():
    from training.config import cpu_walk, rsl_rl_train_cfg

    cfg = cpu_walk()
    sym = rsl_rl_train_cfg(cfg, depth=False)["algorithm"]["symmetry_cfg"]
    assert sym["use_data_augmentation"] and sym["use_mirror_loss"]
    assert sym["mirror_loss_coeff"] == cfg.ppo.mirror_loss_coeff == 1.0
    cfg.ppo.symmetry = False
    assert rsl_rl_train_cfg(cfg, depth=False)["algorithm"]["symmetry_cfg"] is None
