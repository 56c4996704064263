"""Batched, differentiable kinematics of the Unitree G1: FK, Jacobians and CoM in torch.

The kinematic tree is read from MuJoCo's compiled ``g1.xml`` (body offsets, hinge axes and
anchors); the floating base is composed from ``qpos[0:7] = [x, y, z, qw, qx, qy, qz]``. Two
forward-kinematics backends compute the same chain:

* ``backend="torch"`` (default): our own level-by-level composition (all bodies of one tree
  depth in a single batched product). Written because pytorch-kinematics walks the tree one
  frame at a time with ``Transform3d`` objects: the benchmark measures it several times slower
  than a loop of ``mujoco.mj_kinematics`` at B = 4096, while this backend is faster than that loop
  (see docs/kinematics.md for the numbers).
* ``backend="pytorch_kinematics"``: a ``pytorch_kinematics.Chain`` built from the same MJCF
  (``build_chain_from_mjcf(body="pelvis")``); kept as an independent reference for parity tests
  and the benchmark.

Velocity conventions follow MuJoCo: ``qvel[0:3]`` is the pelvis' linear velocity in the world
frame, ``qvel[3:6]`` its angular velocity in the pelvis (body) frame, ``qvel[6:35]`` the hinge
rates. Jacobians map ``qvel`` to world-frame ``[linear; angular]`` velocities of a frame origin,
so ``y_dot = J(q) qvel``.

Entry points validate their inputs (shape, dtype, device, finiteness; this synchronises with the
device) and call ``*_unchecked`` twins, which hot loops may use directly. The leg IK built on
:meth:`G1Kinematics.leg_chain_unchecked` lives in :mod:`torchref.ik`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from torchref.exceptions import ConfigError, KinematicsError, RangeError, UnknownLinkError
from torchref.robots import g1
from torchref.rotations import quat_to_matrix, skew
from torchref.validation import check_finite, check_same_batch, check_tensor

MIN_QUAT_NORM = 1e-6
"""Smallest pelvis-quaternion norm the checked entry points accept (MuJoCo normalises
quaternions; a norm this small is a zeroed or corrupted state, not a rotation)."""

BACKENDS = ("torch", "pytorch_kinematics")


def build_pk_chain(dtype: torch.dtype = torch.float64, device: str | torch.device = "cpu"):
    """A ``pytorch_kinematics.Chain`` of the G1 rooted at ``pelvis`` (free joint excluded).

    Works around two pitfalls of pytorch-kinematics 0.10.0 with mujoco 4.x: its joint-type map is
    keyed by ``mjtJoint`` enums that no longer hash like the ``np.int32`` it is queried with
    (swapped for an int-keyed copy for the duration of the build, then restored), and the free
    joint at the world body is unsupported (we build from ``pelvis`` and compose the base).
    The chain's root frame carries the pelvis' default offset (0, 0, 0.793).
    """
    import pytorch_kinematics.mjcf as pk_mjcf

    xml = g1.absolute_mjcf_xml()
    saved = pk_mjcf.JOINT_TYPE_MAP
    pk_mjcf.JOINT_TYPE_MAP = {int(k): v for k, v in saved.items()}
    try:
        chain = pk_mjcf.build_chain_from_mjcf(xml, body=g1.PELVIS_BODY)
    except Exception as err:  # pytorch-kinematics raises plain KeyError/ValueError
        raise KinematicsError(f"pytorch-kinematics cannot build the G1 chain: {err}") from err
    finally:
        pk_mjcf.JOINT_TYPE_MAP = saved
    return chain.to(dtype=dtype, device=device)


class G1Kinematics:
    """Forward kinematics, Jacobians and centre of mass of the G1, batched in torch.

    Example:
        >>> kin = G1Kinematics(device="cpu", dtype=torch.float64)
        >>> qpos = kin.default_qpos.expand(8, -1)             # (8, 36)
        >>> poses = kin.forward(qpos)                          # name -> (8, 4, 4) world pose
        >>> soles = kin.frame_poses(qpos, ["left_sole", "right_sole"])
        >>> J = kin.jacobian(qpos, ["left_sole"])              # (8, 1, 6, 35), maps qvel
    """

    def __init__(
        self,
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float32,
        backend: str = "torch",
    ) -> None:
        """Read the tree from the MJCF and move the constants to ``device``/``dtype``.

        Args:
            device: Where every tensor lives.
            dtype: Floating dtype of all inputs and outputs.
            backend: ``"torch"`` (own batched FK) or ``"pytorch_kinematics"``.
        """
        if backend not in BACKENDS:
            raise ConfigError(f"backend must be one of {BACKENDS}, got {backend!r}")
        if not dtype.is_floating_point:
            raise ConfigError(f"dtype must be a floating dtype, got {dtype}")
        self.device = torch.device(device)
        self.dtype = dtype
        self.backend = backend
        model = g1.load_model()
        self._read_tree(model)
        self._pk_chain = build_pk_chain(dtype, self.device) if backend != "torch" else None
        if self._pk_chain is not None:
            names = tuple(self._pk_chain.get_joint_parameter_names())
            if names != g1.JOINT_NAMES:
                raise KinematicsError(f"pytorch-kinematics joint order {names} != MuJoCo order")

    # --- construction -------------------------------------------------------------------

    def _t(self, x) -> torch.Tensor:
        return torch.as_tensor(np.asarray(x), dtype=self.dtype, device=self.device)

    def _read_tree(self, model) -> None:
        import mujoco

        names = tuple(model.body(i).name for i in range(1, model.nbody))
        if names != g1.BODY_NAMES:
            raise KinematicsError(f"MJCF body order {names} differs from g1.BODY_NAMES")
        jnames = tuple(model.joint(j).name for j in range(1, model.njnt))
        if jnames != g1.JOINT_NAMES or model.nq != g1.NQ or model.nv != g1.NV:
            raise KinematicsError("MJCF joints differ from g1.JOINT_NAMES / NQ / NV")
        self.body_names: list[str] = list(names)
        self.joint_names: list[str] = list(jnames)
        n = len(names)
        self.nbody = n
        parent = [int(model.body_parentid[i + 1]) - 1 for i in range(n)]  # -1 for the pelvis
        depth = [0] * n
        for i in range(1, n):
            depth[i] = depth[parent[i]] + 1
            if model.body_jntnum[i + 1] != 1:
                raise KinematicsError(f"body {names[i]} must have exactly one joint")
            jid = int(model.body_jntadr[i + 1])
            if model.jnt_type[jid] != int(mujoco.mjtJoint.mjJNT_HINGE) or jid != i:
                raise KinematicsError(f"body {names[i]} must carry hinge {i} in qpos order")
        self._parent = parent
        # Local transform of body i (child of parent[i]) for hinge angle q about axis a anchored
        # at c (body frame): R_loc = R_off Rot(a, q), t_loc = p_off + R_off (c - Rot(a, q) c)
        # = p_off - sin q C1 c - (1 - cos q) C2 c.
        # Rot(a, q) = I + sin q K + (1 - cos q) K^2, so R_loc = C0 + sin q C1 + (1 - cos q) C2
        # with constant C0 = R_off, C1 = R_off K, C2 = R_off K^2 -- one fused expression.
        R_off = np.stack([_quat_np(model.body_quat[i + 1]) for i in range(1, n)])
        p_off = model.body_pos[2:].copy()
        axis = model.jnt_axis[1:].copy()
        anchor = model.jnt_pos[1:].copy()
        K = np.stack([_skew_np(a) for a in axis])
        self._C0 = self._t(R_off)
        self._C1 = self._t(R_off @ K)
        self._C2 = self._t(R_off @ K @ K)
        self._p_off = self._t(p_off)
        self._C1c = self._t(np.einsum("nij,nj->ni", R_off @ K, anchor))
        self._C2c = self._t(np.einsum("nij,nj->ni", R_off @ K @ K, anchor))
        self._axis_b = self._t(axis)
        self._anchor_b = self._t(anchor)
        self._root_R = self._t(_quat_np(model.body_quat[1]))
        self._root_p = self._t(model.body_pos[1])
        # Bodies grouped by tree depth: level d is composed from level d-1 in one batched op.
        self._levels: list[tuple[torch.Tensor, torch.Tensor]] = []
        order = [0]
        pos_in_level = {0: 0}
        prev_level = [0]
        for d in range(1, max(depth) + 1):
            level = [i for i in range(n) if depth[i] == d]
            par_local = [prev_level.index(parent[i]) for i in level]
            for k, i in enumerate(level):
                pos_in_level[i] = k
            self._levels.append(
                (
                    torch.tensor([i - 1 for i in level], device=self.device),  # joint index
                    torch.tensor(par_local, device=self.device),
                )
            )
            order += level
            prev_level = level
        self._perm = torch.tensor([order.index(i) for i in range(n)], device=self.device)
        # Level-ordered, batch-last copies of the local-transform constants for forward().
        jorder = [i - 1 for i in order[1:]]
        self._order = torch.tensor(jorder, device=self.device)
        o = self._order
        # [R | t] constants (3, 4, 29, 1): L = D0 + sin q D1 + (1 - cos q) D2
        self._D0 = torch.cat([self._C0[o], self._p_off[o, :, None]], -1).permute(1, 2, 0)[..., None]
        self._D1 = torch.cat([self._C1[o], -self._C1c[o, :, None]], -1).permute(1, 2, 0)[..., None]
        self._D2 = torch.cat([self._C2[o], -self._C2c[o, :, None]], -1).permute(1, 2, 0)[..., None]
        self._level_slices, self._level_parents = [], []
        start, prev_size = 0, 1
        for jidx, par in self._levels:
            k = len(jidx)
            self._level_slices.append((start, start + k))
            same = prev_size == k and torch.equal(par.cpu(), torch.arange(k))
            # a parent level of one body broadcasts; an identity map needs no gather
            self._level_parents.append(None if (prev_size == 1 or same) else par)
            start, prev_size = start + k, k
        # Ancestor mask: hinge j (child body j + 1) moves body i.
        anc = np.zeros((n, n - 1))
        for i in range(n):
            k = i
            while k > 0:
                anc[i, k - 1] = 1.0
                k = parent[k]
        self._anc_np = anc
        # Fixed frames: every body, the MJCF sites, the soles and the camera.
        frames: dict[str, tuple[int, np.ndarray, np.ndarray]] = {}
        for i, name in enumerate(names):
            frames[name] = (i, np.eye(3), np.zeros(3))
        for s in range(model.nsite):
            site = model.site(s)
            frames[site.name] = (int(site.bodyid[0]) - 1, _quat_np(site.quat), site.pos.copy())
        for side, sole in enumerate(g1.SOLE_FRAMES):
            frames[sole] = (
                names.index(g1.FOOT_BODIES[side]),
                np.eye(3),
                np.array(g1.SOLE_OFFSET_B),
            )
        pitch = g1.CAMERA_PITCH_DOWN_RAD
        c, s_ = math.cos(pitch), math.sin(pitch)
        R_cam = np.array([[c, 0.0, s_], [0.0, 1.0, 0.0], [-s_, 0.0, c]])  # Ry(+pitch): x tilts down
        # optical (x right, y down, z forward) expressed in the mount frame (x fwd, y left, z up)
        R_opt = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
        cam_body = names.index(g1.CAMERA_PARENT_BODY)
        cam_pos = np.array(g1.CAMERA_POS_TORSO)
        frames[g1.CAMERA_FRAME] = (cam_body, R_cam, cam_pos)
        frames[g1.CAMERA_OPTICAL_FRAME] = (cam_body, R_cam @ R_opt, cam_pos)
        self._frames = frames
        self._spec_cache: dict[tuple[str, ...], tuple] = {}
        self._sole_b = self._t(g1.SOLE_OFFSET_B)
        self.frame_names: list[str] = list(frames)
        # Mass properties for the centre of mass.
        mass = model.body_mass[1:].copy()
        self.total_mass = float(mass.sum())
        self._mass = self._t(mass)
        self._ipos = self._t(model.body_ipos[1:])
        # subtree of hinge j = bodies it moves: anc[:, j]
        self._sub_mass = self._t(anc.T @ mass)  # (29,)
        self._anc = self._t(anc)
        self._anc_w = self._t(anc.T * mass[None, :])  # (29, n): mass-weighted subtree selector
        lo, hi = g1.joint_limits()
        self.joint_lower = self._t(lo)
        self.joint_upper = self._t(hi)
        self.default_qpos = self._t(model.key("stand").qpos).unsqueeze(0)
        self._leg_body = [names.index(b) for b in g1.FOOT_BODIES]
        # Per-leg copies (left, right) of the hinge constants: leg_chain_unchecked runs in every
        # IK iteration, so the (2, 6, ...) stacks are made once here.
        legs = lambda x: torch.stack([x[s] for s in g1.LEG_SLICES])  # noqa: E731
        self._leg_C0, self._leg_C1, self._leg_C2 = legs(self._C0), legs(self._C1), legs(self._C2)
        self._leg_P0 = legs(self._p_off)
        self._leg_P1, self._leg_P2 = -legs(self._C1c), -legs(self._C2c)
        self._leg_axis_b, self._leg_anchor_b = legs(self._axis_b), legs(self._anchor_b)

    # --- validation ---------------------------------------------------------------------

    def _check(self, name: str, x, shape: Sequence[int | None]) -> torch.Tensor:
        check_tensor(name, x, shape, device=self.device, dtype=self.dtype)
        return check_finite(name, x)

    def _check_output(self, what: str, out: torch.Tensor, **inputs: torch.Tensor) -> torch.Tensor:
        """Raise :class:`RangeError` naming ``inputs`` if a checked entry point's output
        overflowed (finite but huge positions or rates: a centre of mass 1e38 m out in float32,
        a Jacobian times rates of 1e300); return ``out`` otherwise."""
        if not bool(torch.isfinite(out).all()):
            sizes = ", ".join(f"max |{k}| {float(v.abs().max()):.3g}" for k, v in inputs.items())
            raise RangeError(
                f"{what} overflows {self.dtype} for {' and '.join(inputs)} this large ({sizes})"
            )
        return out

    def check_qpos(self, qpos) -> torch.Tensor:
        """Check configurations for the checked entry points: shape (B, 36), this object's dtype
        and device, finite, and a pelvis quaternion with a direction (norm >= MIN_QUAT_NORM).

        Raises:
            ShapeError, DTypeError, DeviceError, NonFiniteError, RangeError.
        """
        self._check("qpos", qpos, (None, g1.NQ))
        norm = qpos[:, 3:7].norm(dim=-1)
        if bool((norm < MIN_QUAT_NORM).any()):
            b = int(torch.argmin(norm))
            raise RangeError(
                f"qpos[:, 3:7] (the pelvis quaternion, wxyz) must have a norm >= {MIN_QUAT_NORM}; "
                f"row {b} has {float(norm[b]):.3g}"
            )
        return qpos

    def _frame_spec(self, names: Sequence[str]):
        if isinstance(names, str):
            names = [names]
        key = tuple(names)
        cached = self._spec_cache.get(key)
        if cached is not None:  # no host-to-device copies in hot loops after the first call
            return cached
        missing = [n for n in names if n not in self._frames]
        if missing:
            raise UnknownLinkError(
                f"unknown frame name(s) {missing}; known: bodies, sites and "
                f"{list(g1.SOLE_FRAMES) + [g1.CAMERA_FRAME, g1.CAMERA_OPTICAL_FRAME]}"
            )
        idx = torch.tensor([self._frames[n][0] for n in names], device=self.device)
        R = self._t(np.stack([self._frames[n][1] for n in names]))
        p = self._t(np.stack([self._frames[n][2] for n in names]))
        anc = self._anc[idx]
        self._spec_cache[key] = (idx, R, p, anc)
        return self._spec_cache[key]

    # --- forward kinematics -------------------------------------------------------------

    def forward(self, qpos: torch.Tensor) -> dict[str, torch.Tensor]:
        """World poses of every body (checked entry point).

        Args:
            qpos: MuJoCo configurations. Shape: (B, 36).

        Returns:
            Mapping body name (``body_names``, pelvis first) -> homogeneous world pose.
            Shape of each: (B, 4, 4).
        """
        self.check_qpos(qpos)
        R, p = self.forward_unchecked(qpos)
        T = self._check_output("forward(qpos)", _homogeneous(R, p), qpos=qpos)
        return {name: T[:, i] for i, name in enumerate(self.body_names)}

    def forward_unchecked(self, qpos: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """World rotations and positions of every body, no input checks.

        Args:
            qpos: Shape: (B, 36).

        Returns:
            ``(R_w, p_w)`` in ``body_names`` order. Shapes: (B, N, 3, 3), (B, N, 3).
        """
        if self.backend == "pytorch_kinematics":
            return self._forward_pk(qpos)
        # Batch-last layout (3, 4, n, B) of [R | p]: each tree level is three large fused
        # multiply-adds. Batched 3x3/4x4 matmuls on (B, n) stacks run several times slower on
        # the CPU (bmm has a high per-matrix cost for tiny matrices).
        q = qpos[:, g1.HINGE_QPOS_START :].index_select(1, self._order).T  # (29, B), level order
        L = torch.addcmul(self._D0, torch.sin(q), self._D1)
        L = L.addcmul_(1.0 - torch.cos(q), self._D2)  # local [R | t] of every hinge body
        R0 = quat_to_matrix(qpos[:, 3:7]).permute(1, 2, 0)
        Ts = [torch.cat([R0, qpos[:, 0:3].T.unsqueeze(1)], dim=1).unsqueeze(2)]  # (3, 4, 1, B)
        for (lo, hi), par in zip(self._level_slices, self._level_parents):
            Tp = Ts[-1] if par is None else Ts[-1].index_select(2, par)
            Ll = L[:, :, lo:hi]
            Tc = Tp[:, 0:1] * Ll[0:1]  # [R_p R_l | R_p t_l] as sum_j R_p[:, j] * L[j, :]
            Tc = Tc.addcmul_(Tp[:, 1:2], Ll[1:2]).addcmul_(Tp[:, 2:3], Ll[2:3])
            Tc[:, 3] += Tp[:, 3]
            Ts.append(Tc)
        T = torch.cat(Ts, dim=2).index_select(2, self._perm).permute(3, 2, 0, 1)  # (B, N, 3, 4)
        return T[..., :3], T[..., 3]

    def _forward_pk(self, qpos: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        fk = self._pk_chain.forward_kinematics(qpos[:, g1.HINGE_QPOS_START :])
        T = torch.stack([fk[n].get_matrix() for n in self.body_names], dim=1)  # root-relative
        # The chain root already holds the pelvis offset: strip it, then apply the free joint.
        R_rel = self._root_R.T @ T[..., :3, :3]
        p_rel = (self._root_R.T @ (T[..., :3, 3] - self._root_p).unsqueeze(-1)).squeeze(-1)
        R0 = quat_to_matrix(qpos[:, 3:7]).unsqueeze(1)
        R = R0 @ R_rel
        p = qpos[:, None, 0:3] + (R0 @ p_rel.unsqueeze(-1)).squeeze(-1)
        return R, p

    def frame_poses(self, qpos: torch.Tensor, names: Sequence[str]) -> dict[str, torch.Tensor]:
        """World poses of named frames: bodies, MJCF sites, ``left_sole``/``right_sole``,
        ``camera`` and ``camera_optical`` (checked).

        Args:
            qpos: Shape: (B, 36).
            names: Frame names (see ``frame_names``).

        Returns:
            Mapping name -> homogeneous world pose. Shape of each: (B, 4, 4).
        """
        self.check_qpos(qpos)
        spec = self._frame_spec(names)
        R, p = self.frames_unchecked(*self.forward_unchecked(qpos), spec)
        T = self._check_output("frame_poses(qpos)", _homogeneous(R, p), qpos=qpos)
        return {n: T[:, k] for k, n in enumerate([names] if isinstance(names, str) else names)}

    def frame_spec(self, names: Sequence[str]):
        """Pre-resolved frame selection for the ``*_unchecked`` methods (raises on unknown names).

        Returns an opaque tuple; resolve once, reuse in hot loops.
        """
        return self._frame_spec(names)

    def frames_unchecked(
        self, R_w: torch.Tensor, p_w: torch.Tensor, spec
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """World rotations/positions of the frames in ``spec`` from body poses.

        Args:
            R_w: Body rotations from :meth:`forward_unchecked`. Shape: (B, N, 3, 3).
            p_w: Body positions. Shape: (B, N, 3).
            spec: Result of :meth:`frame_spec`.

        Returns:
            ``(R_f, p_f)``. Shapes: (B, F, 3, 3), (B, F, 3).
        """
        idx, R_off, p_off, _ = spec
        Rb = R_w[:, idx]
        return Rb @ R_off, p_w[:, idx] + (Rb @ p_off.unsqueeze(-1)).squeeze(-1)

    # --- Jacobians and velocities -------------------------------------------------------

    def jacobian(self, qpos: torch.Tensor, names: Sequence[str]) -> torch.Tensor:
        """World-frame Jacobians ``[linear; angular]`` of frame origins w.r.t. ``qvel`` (checked).

        ``[v_w; omega_w] = J @ qvel`` with MuJoCo's qvel layout (world linear, body angular base
        velocity), so ``J[..., :3, :]`` equals ``mj_jacBody``/``mj_jacSite``'s ``jacp`` and
        ``J[..., 3:, :]`` their ``jacr``.

        Args:
            qpos: Shape: (B, 36).
            names: Frame names.

        Returns:
            Jacobians. Shape: (B, F, 6, 35).
        """
        self.check_qpos(qpos)
        spec = self._frame_spec(names)
        J = self.jacobian_unchecked(*self.forward_unchecked(qpos), spec)
        return self._check_output("jacobian(qpos)", J, qpos=qpos)

    def jacobian_unchecked(self, R_w: torch.Tensor, p_w: torch.Tensor, spec) -> torch.Tensor:
        """Jacobians from precomputed body poses (see :meth:`jacobian`). Shape: (B, F, 6, 35)."""
        _, p_f = self.frames_unchecked(R_w, p_w, spec)
        anc = spec[3]  # (F, 29)
        axis_w, anchor_w = self._joint_axes_w(R_w, p_w)
        lin = torch.cross(axis_w[:, None], p_f[:, :, None] - anchor_w[:, None], dim=-1)
        lin = lin * anc[..., None]  # (B, F, 29, 3)
        ang = axis_w[:, None] * anc[..., None]
        return self._assemble_jacobian(R_w[:, 0], p_w[:, 0], p_f, lin, ang)

    def _joint_axes_w(self, R_w, p_w):
        Rc = R_w[:, 1:]  # hinge j lives in body j + 1
        axis_w = (Rc @ self._axis_b.unsqueeze(-1)).squeeze(-1)
        anchor_w = p_w[:, 1:] + (Rc @ self._anchor_b.unsqueeze(-1)).squeeze(-1)
        return axis_w, anchor_w

    @staticmethod
    def _assemble_jacobian(R0, p0, p_f, lin, ang) -> torch.Tensor:
        B, F = p_f.shape[:2]
        eye = torch.eye(3, dtype=p_f.dtype, device=p_f.device).expand(B, F, 3, 3)
        # base rotation: v = omega_w x r = -[r]x R0 omega_b
        lin_rot = -skew(p_f - p0[:, None]) @ R0[:, None]
        top = torch.cat([eye, lin_rot, lin.transpose(-1, -2)], dim=-1)
        bot = torch.cat(
            [torch.zeros_like(eye), R0[:, None].expand(B, F, 3, 3), ang.transpose(-1, -2)], dim=-1
        )
        return torch.cat([top, bot], dim=-2)

    def frame_velocities(
        self, qpos: torch.Tensor, qvel: torch.Tensor, names: Sequence[str]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """World linear and angular velocities of frame origins, ``J(q) qvel`` (checked).

        Args:
            qpos: Shape: (B, 36).
            qvel: MuJoCo velocities. Shape: (B, 35).
            names: Frame names.

        Returns:
            ``(v_w, omega_w)``. Shapes: (B, F, 3), (B, F, 3).
        """
        self.check_qpos(qpos)
        self._check("qvel", qvel, (None, g1.NV))
        check_same_batch(qpos=qpos, qvel=qvel)
        J = self.jacobian_unchecked(*self.forward_unchecked(qpos), self._frame_spec(names))
        y = (J @ qvel[:, None, :, None]).squeeze(-1)
        self._check_output("frame_velocities(qpos, qvel)", y, qpos=qpos, qvel=qvel)
        return y[..., :3], y[..., 3:]

    # --- centre of mass -----------------------------------------------------------------

    def com_unchecked(self, R_w: torch.Tensor, p_w: torch.Tensor) -> torch.Tensor:
        """Whole-body centre of mass, world frame. Shape: (B, N, 3, 3), (B, N, 3) -> (B, 3)."""
        c = p_w + (R_w @ self._ipos.unsqueeze(-1)).squeeze(-1)
        return (c * self._mass[:, None]).sum(1) / self.total_mass

    def com_jacobian_unchecked(self, R_w: torch.Tensor, p_w: torch.Tensor) -> torch.Tensor:
        """Jacobian of the CoM w.r.t. ``qvel``. Shape: (B, 3, 35).

        Hinge j moves the bodies of its subtree: its column is
        ``a_j x (sum_i m_i c_i - M_j x_j) / M`` over that subtree (mass M_j, anchor x_j).
        """
        c = p_w + (R_w @ self._ipos.unsqueeze(-1)).squeeze(-1)  # (B, N, 3)
        com = (c * self._mass[:, None]).sum(1) / self.total_mass
        first_moment = self._anc_w @ c  # (B, 29, 3)
        axis_w, anchor_w = self._joint_axes_w(R_w, p_w)
        lin = torch.cross(axis_w, first_moment - self._sub_mass[:, None] * anchor_w, dim=-1)
        lin = lin / self.total_mass
        J = self._assemble_jacobian(
            R_w[:, 0], p_w[:, 0], com[:, None], lin[:, None], torch.zeros_like(lin)[:, None]
        )
        return J[:, 0, :3]

    def com(self, qpos: torch.Tensor) -> torch.Tensor:
        """Whole-body centre of mass (checked). Shape: (B, 36) -> (B, 3)."""
        self.check_qpos(qpos)
        return self._check_output(
            "com(qpos)", self.com_unchecked(*self.forward_unchecked(qpos)), qpos=qpos
        )

    def com_velocity(self, qpos: torch.Tensor, qvel: torch.Tensor) -> torch.Tensor:
        """World CoM velocity ``J_com(q) qvel`` (checked). Shape: (B, 36), (B, 35) -> (B, 3)."""
        self.check_qpos(qpos)
        self._check("qvel", qvel, (None, g1.NV))
        check_same_batch(qpos=qpos, qvel=qvel)
        J = self.com_jacobian_unchecked(*self.forward_unchecked(qpos))
        v = (J @ qvel.unsqueeze(-1)).squeeze(-1)
        return self._check_output("com_velocity(qpos, qvel)", v, qpos=qpos, qvel=qvel)

    # --- legs in the pelvis frame (for the IK) -------------------------------------------

    def leg_chain_unchecked(
        self, q_legs: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Sole poses and Jacobians of both legs in the pelvis frame, no input checks.

        A hand-written serial chain (six fixed steps, batched over rows and legs) instead of
        :meth:`forward_unchecked` + :meth:`jacobian_unchecked`: the leg IK evaluates it in every
        iteration and needs neither the other 17 bodies nor the base columns.

        Args:
            q_legs: Leg joints ``[left, right]``, ``g1.LEG_SLICES`` order. Shape: (N, 2, 6).

        Returns:
            ``(R_sole, p_sole, J)``: sole orientations and positions relative to the pelvis
            frame, and ``J = d[p; theta] / dq`` per leg (rows: linear then angular velocity in
            the pelvis frame). Shapes: (N, 2, 3, 3), (N, 2, 3), (N, 2, 6, 6).
        """
        s, vc = torch.sin(q_legs)[..., None, None], (1.0 - torch.cos(q_legs))[..., None, None]
        R_loc = self._leg_C0 + s * self._leg_C1 + vc * self._leg_C2  # (N, 2, 6, 3, 3)
        t_loc = self._leg_P0 + s[..., 0] * self._leg_P1 + vc[..., 0] * self._leg_P2
        R = torch.eye(3, dtype=q_legs.dtype, device=q_legs.device).expand(*q_legs.shape[:2], 3, 3)
        p = torch.zeros_like(t_loc[:, :, 0])
        axes, anchors = [], []
        axis_b, anchor_b = self._leg_axis_b, self._leg_anchor_b
        for j in range(6):  # serial chain: 6 fixed steps, batched over envs and legs
            # matrix-vector products as broadcast sums: faster than bmm on 3x3 stacks
            p = p + (R * t_loc[:, :, j, None, :]).sum(-1)
            R = R @ R_loc[:, :, j]
            axes.append((R * axis_b[:, j, None, :]).sum(-1))
            anchors.append(p + (R * anchor_b[:, j, None, :]).sum(-1))
        p_s = p + (R * self._sole_b).sum(-1)
        axis = torch.stack(axes, dim=-1)  # (N, 2, 3, 6)
        anchor = torch.stack(anchors, dim=-1)
        lin = torch.cross(axis, p_s.unsqueeze(-1) - anchor, dim=-2)
        return R, p_s, torch.cat([lin, axis], dim=-2)


def _homogeneous(R: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    T = torch.zeros(*R.shape[:-2], 4, 4, dtype=R.dtype, device=R.device)
    T[..., :3, :3] = R
    T[..., :3, 3] = p
    T[..., 3, 3] = 1.0
    return T


def _quat_np(q) -> np.ndarray:
    w, x, y, z = (float(v) for v in q / np.linalg.norm(q))
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _skew_np(a) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
