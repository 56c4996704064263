"""G1 kinematics: constants vs the MJCF, FK/Jacobian/CoM parity with MuJoCo, autograd, errors."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
import torch

from torchref.exceptions import (
    ConfigError,
    DeviceError,
    DTypeError,
    NonFiniteError,
    ShapeError,
    UnknownLinkError,
)
from torchref.kinematics import G1Kinematics
from torchref.robots import g1
from torchref.rotations import so3_log

EXTRA_FRAMES = ["left_sole", "right_sole", "camera", "camera_optical"]


@pytest.fixture(scope="module")
def kin64() -> G1Kinematics:
    return G1Kinematics(device="cpu", dtype=torch.float64)


@pytest.fixture(scope="module")
def mj_extra():
    """MuJoCo model with the sole and camera frames added as sites through MjSpec.

    MuJoCo then composes them itself, independently of our frame code.
    """
    spec = mujoco.MjSpec.from_file(str(g1.mjcf_path("g1.xml")))
    spec.meshdir = str(g1.mesh_dir())
    for side, name in enumerate(g1.SOLE_FRAMES):
        spec.body(g1.FOOT_BODIES[side]).add_site(name=name, pos=list(g1.SOLE_OFFSET_B))
    half = 0.5 * g1.CAMERA_PITCH_DOWN_RAD
    q_cam = np.array([math.cos(half), 0.0, math.sin(half), 0.0])  # rotation about +y
    # optical frame: z_opt = x_mount, x_opt = -y_mount, y_opt = -z_mount
    R_opt = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    q_opt = np.zeros(4)
    mujoco.mju_mat2Quat(q_opt, R_opt.flatten())
    q_cam_opt = np.zeros(4)
    mujoco.mju_mulQuat(q_cam_opt, q_cam, q_opt)
    torso = spec.body(g1.CAMERA_PARENT_BODY)
    torso.add_site(name="camera", pos=list(g1.CAMERA_POS_TORSO), quat=list(q_cam))
    torso.add_site(name="camera_optical", pos=list(g1.CAMERA_POS_TORSO), quat=list(q_cam_opt))
    model = spec.compile()
    return model, mujoco.MjData(model)


def random_qpos(n: int, lo: torch.Tensor, hi: torch.Tensor, dtype=torch.float64) -> torch.Tensor:
    """Random base pose (position in a 4 m box, uniform orientation), joints within limits."""
    q = torch.zeros(n, g1.NQ, dtype=dtype)
    q[:, 0:2] = torch.rand(n, 2, dtype=dtype) * 4 - 2
    q[:, 2] = torch.rand(n, dtype=dtype) * 1.5
    quat = torch.randn(n, 4, dtype=dtype)
    q[:, 3:7] = quat / quat.norm(dim=-1, keepdim=True)
    q[:, 7:] = lo + (hi - lo) * torch.rand(n, 29, dtype=dtype)
    return q


def rot_angle(Ra: torch.Tensor, Rb: torch.Tensor) -> torch.Tensor:
    return so3_log(Ra @ Rb.transpose(-1, -2)).norm(dim=-1)


# --- constants --------------------------------------------------------------------------


def test_constants_match_the_mjcf():
    model = g1.load_model()
    assert (model.nq, model.nv, model.nu) == (g1.NQ, g1.NV, g1.NU)
    assert tuple(model.body(i).name for i in range(1, model.nbody)) == g1.BODY_NAMES
    assert tuple(model.joint(j).name for j in range(1, model.njnt)) == g1.JOINT_NAMES
    assert model.joint(0).name == g1.FREE_JOINT_NAME
    # qpos addresses: hinge i at qpos[7 + i], qvel[6 + i]
    for i, name in enumerate(g1.JOINT_NAMES):
        assert model.joint(name).qposadr[0] == 7 + i and model.joint(name).dofadr[0] == 6 + i
    for body in (*g1.FOOT_BODIES, *g1.SELF_OCCLUSION_BODIES, g1.TORSO_BODY, g1.PELVIS_BODY):
        assert body in g1.BODY_NAMES
    for side, site in enumerate(g1.FOOT_SITES):
        assert model.body(int(model.site(site).bodyid[0])).name == g1.FOOT_BODIES[side]
        np.testing.assert_array_equal(model.site(site).pos, np.zeros(3))
    assert len(g1.SELF_OCCLUSION_BODIES) == 8
    assert g1.WAIST_JOINTS == ("waist_yaw_joint", "waist_roll_joint", "waist_pitch_joint")
    assert len(g1.ARM_JOINTS) == 14 and all(
        "shoulder" in j or "elbow" in j or "wrist" in j for j in g1.ARM_JOINTS
    )


def test_limits_and_default_pose_are_read_from_the_model():
    model = g1.load_model()
    lo, hi = g1.joint_limits()
    np.testing.assert_array_equal(np.array([lo, hi]).T, model.jnt_range[1:])
    # golden values from g1.xml: left hip pitch range -2.5307..2.8798, knee torque 139 N m
    assert (lo[0], hi[0]) == (-2.5307, 2.8798)
    tau = g1.torque_limits()
    assert tau[g1.JOINT_NAMES.index("left_knee_joint")] == 139.0
    assert tau[g1.JOINT_NAMES.index("left_wrist_yaw_joint")] == 5.0
    q0 = g1.default_qpos()
    np.testing.assert_array_equal(q0, model.key("stand").qpos)
    assert q0[2] == 0.79 and q0[3:7] == [1.0, 0.0, 0.0, 0.0]
    assert all(lo_i <= v <= hi_i for v, lo_i, hi_i in zip(q0[7:], lo, hi))


def test_sole_offset_is_the_bottom_of_the_foot_spheres():
    model = g1.load_model()
    foot = model.body(g1.FOOT_BODIES[0]).id
    spheres = [
        g for g in range(model.ngeom)
        if model.geom_bodyid[g] == foot and model.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE
    ]  # fmt: skip
    assert len(spheres) == 4
    bottoms = [model.geom_pos[g][2] - model.geom_size[g][0] for g in spheres]
    # centres at z = -0.03, radius 0.005 -> lowest points at -0.035
    np.testing.assert_allclose(bottoms, [g1.SOLE_OFFSET_B[2]] * 4, atol=1e-12)


def test_camera_mount_sits_on_the_chest_surface():
    import trimesh

    mesh = trimesh.load(str(g1.mesh_dir() / "torso_link_rev_1_0.STL"))  # torso_link frame
    x, y, z = g1.CAMERA_POS_TORSO
    section = mesh.section(plane_origin=[0, 0, z], plane_normal=[0, 0, 1])
    v = section.vertices
    front = v[np.abs(v[:, 1] - y) < 0.03, 0].max()
    gap = x - front
    assert 0.005 < gap < 0.03, f"camera {gap:.4f} m in front of the chest surface"
    # the anchor's waist-yaw offset (0.153, 0, 0.107) expressed in torso_link at zero waist
    model = g1.load_model()
    torso = model.body(g1.TORSO_BODY)
    waist_roll = model.body("waist_roll_link")
    np.testing.assert_allclose(torso.pos + waist_roll.pos, [-0.0039635, 0.0, 0.044])
    assert z == pytest.approx(0.107 - 0.044, abs=1e-12)


# --- forward kinematics -----------------------------------------------------------------


def test_entry_point_shapes_and_names(kin64):
    qpos = kin64.default_qpos.expand(3, -1)
    poses = kin64.forward(qpos)
    assert kin64.body_names[0] == "pelvis" and list(poses) == kin64.body_names
    assert len(kin64.body_names) == 30
    for T in poses.values():
        assert T.shape == (3, 4, 4) and T.dtype == torch.float64
        torch.testing.assert_close(
            T[:, 3], torch.tensor([[0.0, 0.0, 0.0, 1.0]] * 3, dtype=torch.float64)
        )
    # the free joint at its keyframe puts the pelvis at (0, 0, 0.79)
    torch.testing.assert_close(
        poses["pelvis"][0, :3, 3], torch.tensor([0.0, 0.0, 0.79], dtype=torch.float64)
    )


@pytest.mark.parametrize("backend", ["torch", "pytorch_kinematics"])
def test_fk_matches_mujoco_1000_random_configs(kin64, mj_extra, backend):
    kin = kin64 if backend == "torch" else G1Kinematics(dtype=torch.float64, backend=backend)
    model, data = mj_extra
    n = 1000
    qpos = random_qpos(n, kin.joint_lower, kin.joint_upper)
    R, p = kin.forward_unchecked(qpos)
    Rf, pf = kin.frames_unchecked(R, p, kin.frame_spec(EXTRA_FRAMES + list(g1.FOOT_SITES)))
    xpos = np.zeros((n, 30, 3))
    xmat = np.zeros((n, 30, 9))
    spos = np.zeros((n, len(EXTRA_FRAMES) + 2, 3))
    smat = np.zeros((n, len(EXTRA_FRAMES) + 2, 9))
    site_ids = [model.site(s).id for s in EXTRA_FRAMES + list(g1.FOOT_SITES)]
    for b in range(n):
        data.qpos[:] = qpos[b].numpy()
        mujoco.mj_kinematics(model, data)
        xpos[b], xmat[b] = data.xpos[1:], data.xmat[1:]
        spos[b], smat[b] = data.site_xpos[site_ids], data.site_xmat[site_ids]
    dp = (p - torch.from_numpy(xpos)).norm(dim=-1)
    da = rot_angle(R, torch.from_numpy(xmat).view(n, 30, 3, 3))
    assert dp.max() <= 1e-6 and da.max() <= 1e-6, (dp.max(), da.max())
    dp = (pf - torch.from_numpy(spos)).norm(dim=-1)
    da = rot_angle(Rf, torch.from_numpy(smat).view(n, -1, 3, 3))
    assert dp.max() <= 1e-6 and da.max() <= 1e-6, (dp.max(), da.max())


def test_fk_float32_close_to_float64(kin64):
    kin32 = G1Kinematics(dtype=torch.float32)
    qpos = random_qpos(256, kin64.joint_lower, kin64.joint_upper)
    _, p64 = kin64.forward_unchecked(qpos)
    _, p32 = kin32.forward_unchecked(qpos.float())
    assert (p32.double() - p64).abs().max() < 2e-5


def test_camera_frame_points_forward_and_65_deg_down(kin64):
    T = kin64.frame_poses(kin64.default_qpos, ["camera", "camera_optical", "torso_link"])
    Rc, Ro = T["camera"][0, :3, :3], T["camera_optical"][0, :3, :3]
    c, s = math.cos(math.radians(65)), math.sin(math.radians(65))
    # standing upright with zero waist angles: the optical axis is (cos 65, 0, -sin 65)
    torch.testing.assert_close(Rc[:, 0], torch.tensor([c, 0.0, -s], dtype=torch.float64))
    torch.testing.assert_close(Ro[:, 2], Rc[:, 0])  # optical z = mount x
    torch.testing.assert_close(Ro[:, 0], -Rc[:, 1])  # image x to the robot's right
    torch.testing.assert_close(Ro[:, 1], -Rc[:, 2])  # image y downwards
    # origin: torso origin + (0.085, 0, 0.063); torso at (-0.0039635, 0, 0.79 + 0.044)
    want = torch.tensor([-0.0039635 + 0.085, 0.0, 0.79 + 0.044 + 0.063], dtype=torch.float64)
    torch.testing.assert_close(T["camera"][0, :3, 3], want)


def test_fk_runs_on_device(device):
    kin = G1Kinematics(device=device, dtype=torch.float32)
    qpos = kin.default_qpos.expand(4, -1).clone()
    poses = kin.forward(qpos)
    assert poses["torso_link"].device.type == device.type
    # keyframe: legs straight; sole = pelvis z 0.79 minus the leg chain's z offsets
    z = kin.frame_poses(qpos, ["left_sole"])["left_sole"][:, 2, 3].cpu()
    leg = 0.1027 + 0.030465 + 0.12412 + 0.17734 + 0.30001 + 0.017558 + 0.035  # see g1.xml
    # the hip roll / knee quats (+-10 deg pitch) change z only at the 1e-3 level: compare loosely
    assert torch.all((z - (0.79 - leg)).abs() < 5e-3)


def test_gradcheck_through_fk(kin64):
    qpos = kin64.default_qpos.clone() + 0.1 * torch.randn(1, 36, dtype=torch.float64)
    qpos.requires_grad_(True)
    spec = kin64.frame_spec(["left_sole", "camera", "right_wrist_yaw_link"])

    def f(q):
        R, p = kin64.frames_unchecked(*kin64.forward_unchecked(q), spec)
        return torch.cat([R.flatten(), p.flatten()])

    assert torch.autograd.gradcheck(f, (qpos,))


def test_pk_backend_gradients_match_torch_backend(kin64):
    kpk = G1Kinematics(dtype=torch.float64, backend="pytorch_kinematics")
    qpos = random_qpos(4, kin64.joint_lower, kin64.joint_upper).requires_grad_(True)
    g = []
    for k in (kin64, kpk):
        _, p = k.forward_unchecked(qpos)
        (gq,) = torch.autograd.grad(p.square().sum(), qpos)
        g.append(gq)
    # pytorch-kinematics stores the MJCF offsets in float32 (FK differs by ~3e-8 m), hence 2e-5
    torch.testing.assert_close(g[0], g[1], atol=2e-5, rtol=2e-5)


# --- Jacobians, velocities, centre of mass ----------------------------------------------


def test_jacobians_match_mj_jac(kin64, mj_extra):
    model, data = mj_extra
    names = kin64.body_names + EXTRA_FRAMES + list(g1.FOOT_SITES)
    qpos = random_qpos(40, kin64.joint_lower, kin64.joint_upper)
    J = kin64.jacobian(qpos, names)
    assert J.shape == (40, len(names), 6, 35)
    jacp, jacr = np.zeros((3, 35)), np.zeros((3, 35))
    worst = 0.0
    for b in range(40):
        data.qpos[:] = qpos[b].numpy()
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        for k, name in enumerate(names):
            if name in kin64.body_names:
                mujoco.mj_jacBody(model, data, jacp, jacr, model.body(name).id)
            else:
                mujoco.mj_jacSite(model, data, jacp, jacr, model.site(name).id)
            ref = np.vstack([jacp, jacr])
            worst = max(worst, float(np.abs(J[b, k].numpy() - ref).max()))
    assert worst < 1e-10


def test_jacobian_matches_finite_differences_of_fk(kin64):
    model = g1.load_model()
    names = ["left_sole", "right_sole", "camera", "left_wrist_yaw_link", "pelvis"]
    spec = kin64.frame_spec(names)
    qpos = random_qpos(10, kin64.joint_lower, kin64.joint_upper)
    qvel = torch.randn(10, 35, dtype=torch.float64)
    h = 1e-6
    qp, qm = qpos.numpy().copy(), qpos.numpy().copy()
    for b in range(10):  # MuJoCo's own integrator: body-frame angular base velocity
        mujoco.mj_integratePos(model, qp[b], qvel[b].numpy(), h)
        mujoco.mj_integratePos(model, qm[b], qvel[b].numpy(), -h)
    Rp, pp = kin64.frames_unchecked(*kin64.forward_unchecked(torch.from_numpy(qp)), spec)
    Rm, pm = kin64.frames_unchecked(*kin64.forward_unchecked(torch.from_numpy(qm)), spec)
    v_fd = (pp - pm) / (2 * h)
    w_fd = so3_log(Rp @ Rm.transpose(-1, -2)) / (2 * h)
    v, w = kin64.frame_velocities(qpos, qvel, names)
    torch.testing.assert_close(v, v_fd, atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(w, w_fd, atol=1e-6, rtol=1e-6)


def test_frame_velocities_match_mj_object_velocity(kin64):
    model = g1.load_model()
    data = mujoco.MjData(model)
    qpos = random_qpos(20, kin64.joint_lower, kin64.joint_upper)
    qvel = torch.randn(20, 35, dtype=torch.float64)
    v, w = kin64.frame_velocities(qpos, qvel, kin64.body_names)
    res = np.zeros(6)
    for b in range(20):
        data.qpos[:], data.qvel[:] = qpos[b].numpy(), qvel[b].numpy()
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_comVel(model, data)
        for i in range(30):
            mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_XBODY, i + 1, res, 0)
            np.testing.assert_allclose(w[b, i].numpy(), res[:3], atol=1e-10)  # [rot; lin]
            np.testing.assert_allclose(v[b, i].numpy(), res[3:], atol=1e-10)


def test_com_and_com_velocity_match_mujoco(kin64):
    model = g1.load_model()
    data = mujoco.MjData(model)
    qpos = random_qpos(20, kin64.joint_lower, kin64.joint_upper)
    qvel = torch.randn(20, 35, dtype=torch.float64)
    com, vcom = kin64.com(qpos), kin64.com_velocity(qpos, qvel)
    jac = np.zeros((3, 35))
    for b in range(20):
        data.qpos[:] = qpos[b].numpy()
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_jacSubtreeCom(model, data, jac, 1)
        np.testing.assert_allclose(com[b].numpy(), data.subtree_com[1], atol=1e-12)
        np.testing.assert_allclose(vcom[b].numpy(), jac @ qvel[b].numpy(), atol=1e-10)
    assert kin64.total_mass == pytest.approx(float(model.body_mass.sum()))


# --- the hand-written leg chain of the IK -----------------------------------------------


def _legs(qpos: torch.Tensor) -> torch.Tensor:
    """Leg joints ``[left, right]`` of MuJoCo configurations. Shape: (B, 36) -> (B, 2, 6)."""
    hinges = qpos[:, g1.HINGE_QPOS_START :]
    return torch.stack([hinges[:, s] for s in g1.LEG_SLICES], dim=1)


def test_leg_chain_jacobian_matches_central_differences(kin64):
    """Each column of ``J = d[p; theta]/dq`` against central differences of the chain's own
    FK: positions directly, orientations through ``log(R(q + h) R(q - h)^T) / 2h``."""
    q = _legs(random_qpos(32, kin64.joint_lower, kin64.joint_upper))
    _, _, J = kin64.leg_chain_unchecked(q)
    assert J.shape == (32, 2, 6, 6) and J.dtype == torch.float64
    h = 1e-6
    for j in range(6):
        dq = torch.zeros_like(q)
        dq[..., j] = h  # both legs at once: they are independent chains
        Rp, pp, _ = kin64.leg_chain_unchecked(q + dq)
        Rm, pm, _ = kin64.leg_chain_unchecked(q - dq)
        v_fd = (pp - pm) / (2 * h)
        w_fd = so3_log(Rp @ Rm.transpose(-1, -2)) / (2 * h)
        torch.testing.assert_close(J[..., :3, j], v_fd, atol=1e-8, rtol=0)
        torch.testing.assert_close(J[..., 3:, j], w_fd, atol=1e-8, rtol=0)


def test_leg_chain_sole_poses_match_forward_and_mujoco(kin64, mj_extra):
    """The chain's pelvis-frame sole poses, moved by the pelvis pose, are the sole frames of
    the full tree (:meth:`G1Kinematics.forward`) and MuJoCo's sole sites."""
    model, data = mj_extra
    qpos = random_qpos(40, kin64.joint_lower, kin64.joint_upper)
    R_s, p_s, _ = kin64.leg_chain_unchecked(_legs(qpos))
    T_pel = kin64.forward(qpos)[g1.PELVIS_BODY]
    R0, p0 = T_pel[:, None, :3, :3], T_pel[:, None, :3, 3]
    R_w, p_w = R0 @ R_s, p0 + (R0 @ p_s.unsqueeze(-1)).squeeze(-1)
    soles = kin64.frame_poses(qpos, list(g1.SOLE_FRAMES))
    for side, name in enumerate(g1.SOLE_FRAMES):
        torch.testing.assert_close(p_w[:, side], soles[name][:, :3, 3], atol=1e-12, rtol=0)
        torch.testing.assert_close(R_w[:, side], soles[name][:, :3, :3], atol=1e-12, rtol=0)
    site_ids = [model.site(n).id for n in g1.SOLE_FRAMES]
    for b in range(40):
        data.qpos[:] = qpos[b].numpy()
        mujoco.mj_kinematics(model, data)
        for side, sid in enumerate(site_ids):
            np.testing.assert_allclose(p_w[b, side].numpy(), data.site_xpos[sid], atol=1e-10)
            np.testing.assert_allclose(
                R_w[b, side].numpy(), data.site_xmat[sid].reshape(3, 3), atol=1e-10
            )


# --- bad input --------------------------------------------------------------------------


def test_bad_inputs_raise_typed_errors(kin64):
    q = kin64.default_qpos.clone()
    with pytest.raises(ShapeError, match="qpos"):
        kin64.forward(torch.zeros(2, 35, dtype=torch.float64))
    with pytest.raises(ShapeError, match="qpos"):
        kin64.forward(torch.zeros(36, dtype=torch.float64))
    bad = q.clone()
    bad[0, 9] = float("nan")
    with pytest.raises(NonFiniteError, match="qpos"):
        kin64.forward(bad)
    bad[0, 9] = float("inf")
    with pytest.raises(NonFiniteError, match="qpos"):
        kin64.jacobian(bad, ["left_sole"])
    with pytest.raises(DTypeError, match="qpos"):
        kin64.forward(q.float())
    with pytest.raises(DTypeError, match="qpos"):
        kin64.forward(q.numpy())
    with pytest.raises(UnknownLinkError, match="left_toe"):
        kin64.frame_poses(q, ["left_sole", "left_toe"])
    with pytest.raises(UnknownLinkError):
        kin64.jacobian(q, ["nope"])
    with pytest.raises(ShapeError, match="qvel"):
        kin64.frame_velocities(q, torch.zeros(1, 36, dtype=torch.float64), ["pelvis"])
    with pytest.raises(ShapeError, match="batch"):
        kin64.frame_velocities(q, torch.zeros(2, 35, dtype=torch.float64), ["pelvis"])
    with pytest.raises(ConfigError, match="backend"):
        G1Kinematics(backend="pinocchio")
    if torch.cuda.is_available():
        with pytest.raises(DeviceError, match="qpos"):
            kin64.forward(q.cuda())


def test_checked_entry_points_refuse_a_quaternion_without_direction():
    from torchref.exceptions import RangeError

    kin = G1Kinematics()
    for norm in (0.0, 1e-30):
        qpos = kin.default_qpos.clone().reshape(1, 36)
        qpos[:, 3:7] = torch.tensor([norm, 0.0, 0.0, 0.0])
        with pytest.raises(RangeError, match="pelvis quaternion"):
            kin.forward(qpos)
        with pytest.raises(RangeError, match="pelvis quaternion"):
            kin.com(qpos)
    R, p = kin.forward_unchecked(torch.zeros(1, 36))  # the unchecked path: finite, no raise
    assert torch.isfinite(R).all() and torch.isfinite(p).all()


def test_checked_entry_points_refuse_an_overflowing_output():
    """Fuzz find: a float32 pelvis 1e38 m out gave com -inf and com_velocity NaN; the checked
    entry points now raise a RangeError naming qpos / qvel instead."""
    from torchref.exceptions import RangeError

    kin = G1Kinematics()  # float32
    qpos = kin.default_qpos.clone().reshape(1, 36)
    qpos[0, 2] = -3.4e38
    qvel = torch.full((1, 35), 1.2e16)
    with pytest.raises(RangeError, match="com\\(qpos\\) overflows torch.float32 for qpos"):
        kin.com(qpos)
    with pytest.raises(RangeError, match="com_velocity\\(qpos, qvel\\) overflows.*qpos and qvel"):
        kin.com_velocity(qpos, qvel)
    qpos[0, 2] = 1e6  # far out, but representable: finite everywhere
    assert torch.isfinite(kin.com(qpos)).all()
    assert torch.isfinite(kin.jacobian(qpos, ["left_sole"])).all()
