"""Benchmark: batched G1 FK / Jacobians / IK and CLF rewards vs MuJoCo loops (JSON lines).

Run: ``.venv/bin/python benchmarks/bench_kinematics.py``. Every baseline is measured in the same
run on the same batch. Medians over repeats after a warm-up; float32 unless a name says f64.
Torch threads: 2, or ``TORCHREF_BENCH_THREADS`` (on a shared, oversubscribed machine OpenMP's
two threads wait on each other and small-tensor ops slow down by 10x or more; 1 avoids that).
"""

from __future__ import annotations

import os

import mujoco
import numpy as np
import scipy.optimize
import torch
from common import emit as _emit_json  # noqa: E402
from common import median_seconds  # noqa: E402

from torchref import clf
from torchref.compiling import compiled  # noqa: E402
from torchref.ik import IKConfig, IKTarget, ik_unchecked
from torchref.kinematics import G1Kinematics
from torchref.robots import g1

THREADS = int(os.environ.get("TORCHREF_BENCH_THREADS", "2"))
DEVICE = f"cpu (2-core x86-64, torch 2.13, {THREADS} thread(s))"
FRAMES = ["left_sole", "right_sole", "camera", "pelvis"]


def median_time(fn, repeats: int, warmup: int = 2) -> float:
    return median_seconds(fn, repeats, warmup)


def emit(name, value, unit, baseline, baseline_value):
    speedup = None if baseline_value is None else baseline_value / value
    _emit_json(name, value, unit, baseline, baseline_value, speedup, DEVICE)


def random_qpos(kin: G1Kinematics, n: int) -> torch.Tensor:
    gen = torch.Generator().manual_seed(0)
    q = kin.default_qpos.repeat(n, 1).double()
    q[:, :3] += torch.rand(n, 3, generator=gen, dtype=torch.float64) * 0.2
    lo, hi = kin.joint_lower.double(), kin.joint_upper.double()
    q[:, 7:] = lo + (hi - lo) * torch.rand(n, 29, generator=gen, dtype=torch.float64)
    return q


def mujoco_fk_loop(model, data, qpos: np.ndarray):
    xpos = np.empty((len(qpos), model.nbody - 1, 3))
    xmat = np.empty((len(qpos), model.nbody - 1, 9))

    def run():
        for b in range(len(qpos)):
            data.qpos[:] = qpos[b]
            mujoco.mj_kinematics(model, data)
            xpos[b] = data.xpos[1:]
            xmat[b] = data.xmat[1:]

    return run


def mujoco_jac_loop(model, data, qpos: np.ndarray, site_ids, body_ids):
    out = np.empty((len(qpos), len(site_ids) + len(body_ids), 6, model.nv))

    def run():
        for b in range(len(qpos)):
            data.qpos[:] = qpos[b]
            mujoco.mj_kinematics(model, data)
            mujoco.mj_comPos(model, data)
            k = 0
            for s in site_ids:
                mujoco.mj_jacSite(model, data, out[b, k, :3], out[b, k, 3:], s)
                k += 1
            for i in body_ids:
                mujoco.mj_jacBody(model, data, out[b, k, :3], out[b, k, 3:], i)
                k += 1

    return run


def scipy_ik_loop(model, data, targets: np.ndarray, q0: np.ndarray, site_ids):
    """Per-env scipy least_squares (trust-region reflective, MuJoCo FK + analytic Jacobian)."""
    lo = model.jnt_range[1:13, 0]
    hi = model.jnt_range[1:13, 1]

    def residual(x, b):
        data.qpos[7:19] = x
        mujoco.mj_kinematics(model, data)
        return np.concatenate([data.site_xpos[s] - targets[b, k] for k, s in enumerate(site_ids)])

    def jac(x, b):
        data.qpos[7:19] = x
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        J = np.zeros((6, 12))
        jp = np.zeros((3, model.nv))
        for k, s in enumerate(site_ids):
            mujoco.mj_jacSite(model, data, jp, None, s)
            J[3 * k : 3 * k + 3] = jp[:, 6:18]
        return J

    def run():
        for b in range(len(targets)):
            data.qpos[:] = q0[b]
            scipy.optimize.least_squares(
                residual, q0[b, 7:19], jac=jac, bounds=(lo, hi), args=(b,), xtol=1e-10
            )

    return run


def main() -> None:
    torch.set_num_threads(THREADS)
    kin = G1Kinematics(dtype=torch.float32)
    kin_pk = G1Kinematics(dtype=torch.float32, backend="pytorch_kinematics")
    spec = kin.frame_spec(FRAMES)
    model = g1.load_model()
    data = mujoco.MjData(model)
    site_model = _model_with_frame_sites()
    site_data = mujoco.MjData(site_model)
    site_ids = [site_model.site(n).id for n in FRAMES[:3]]
    body_ids = [site_model.body("pelvis").id]

    mj_name = "mujoco.mj_kinematics loop"
    jac_name = "mj_kinematics + mj_comPos + mj_jacSite/mj_jacBody loop"
    for B in (1, 64, 4096):
        q64 = random_qpos(kin, B)
        q = q64.float()
        reps = 20 if B < 4096 else 7
        few = max(3, reps // 2)
        t_mj = median_time(mujoco_fk_loop(model, data, q64.numpy()), few)
        t_ours = median_time(lambda q=q: kin.forward_unchecked(q), reps)
        emit(f"fk_B{B}", t_ours * 1e3, "ms", mj_name, t_mj * 1e3)
        t_pk = median_time(lambda q=q: kin_pk.forward_unchecked(q), few)
        emit(f"fk_pytorch_kinematics_B{B}", t_pk * 1e3, "ms", mj_name, t_mj * 1e3)
        jac_loop = mujoco_jac_loop(site_model, site_data, q64.numpy(), site_ids, body_ids)
        t_mjj = median_time(jac_loop, few)
        t_j = median_time(lambda q=q: kin.jacobian_unchecked(*kin.forward_unchecked(q), spec), reps)
        emit(f"jacobian_4frames_B{B}", t_j * 1e3, "ms", jac_name, t_mjj * 1e3)

    # IK: targets from FK of walking-range leg configurations (float32, one start per env:
    # enough in this range; the default 8 starts are for the full joint box)
    box_lo = torch.tensor([-1.0, -0.2, -0.4, 0.1, -0.6, -0.2], dtype=torch.float64)
    box_hi = torch.tensor([0.6, 0.3, 0.4, 1.8, 0.4, 0.2], dtype=torch.float64)
    mirror = torch.tensor([1.0, -1.0, -1.0, 1.0, 1.0, -1.0], dtype=torch.float64)
    kin64 = G1Kinematics(dtype=torch.float64)
    foot_ids = [model.site(s).id for s in g1.FOOT_SITES]
    ik_cfg = IKConfig(iterations=40, seeds=1)
    for B in (1, 64, 4096):
        gen = torch.Generator().manual_seed(1)
        qt = kin64.default_qpos.repeat(B, 1)
        r = torch.rand(B, 2, 6, generator=gen, dtype=torch.float64)
        qt[:, 7:13] = box_lo + (box_hi - box_lo) * r[:, 0]
        qt[:, 13:19] = (box_lo + (box_hi - box_lo) * r[:, 1]) * mirror
        R, p = kin64.forward_unchecked(qt)
        Rs, ps = kin64.frames_unchecked(R, p, kin64.frame_spec(list(g1.SOLE_FRAMES)))
        tgt = IKTarget(p[:, 0].float(), R[:, 0].float(), ps.float(), Rs.float(), qt[:, 19:].float())
        t_ik = median_time(lambda t=tgt: ik_unchecked(kin, t, ik_cfg), 3 if B < 4096 else 1, 1)
        res = ik_unchecked(kin, tgt, ik_cfg)
        n_base = min(B, 64)
        feet = kin64.frames_unchecked(R, p, kin64.frame_spec(list(g1.FOOT_SITES)))[1].numpy()
        q0 = kin64.default_qpos.repeat(n_base, 1).numpy()
        t_sc = median_time(scipy_ik_loop(model, data, feet[:n_base], q0, foot_ids), 1, 0)
        t_sc *= B / n_base
        name = "scipy least_squares loop (foot positions only)"
        if n_base < B:
            name += f", extrapolated x{B // n_base} from {n_base} envs"
        emit(f"ik_B{B}", t_ik * 1e3, "ms", name, t_sc * 1e3)
        frac = float(res.converged.float().mean())
        emit(f"ik_converged_fraction_B{B}", frac, "fraction", "none", None)

    # CLF rewards on precomputed outputs, 4096 envs
    B = 4096
    reward = clf.G1CLFReward(dtype=torch.float32)
    gen = torch.Generator().manual_seed(2)

    def rnd(*shape):
        return torch.randn(*shape, generator=gen)

    rot = lambda: torch.linalg.qr(rnd(B, 3, 3))[0].contiguous()  # noqa: E731
    outs = {
        "pelvis": [clf.EuclideanOutput(rnd(B, 3), rnd(B, 3), rnd(B, 3), rnd(B, 3)),
                   clf.RotationOutput(rot(), rot(), rnd(B, 3), rnd(B, 3))],
        "swing_foot": [clf.EuclideanOutput(rnd(B, 3), rnd(B, 3), rnd(B, 3), rnd(B, 3)),
                       clf.RotationOutput(rot(), rot(), rnd(B, 3), rnd(B, 3))],
        "joints": [clf.EuclideanOutput(rnd(B, 17), rnd(B, 17), rnd(B, 17), rnd(B, 17))],
    }  # fmt: skip
    V_prev = {k: torch.rand(B, generator=gen) for k in outs}
    has = torch.ones(B, dtype=torch.bool)
    t_clf = median_time(lambda: reward.terms(outs, V_prev, has), 30, 5)
    P_full = {k: torch.from_numpy(o.P).float() for k, o in reward.objectives.items()}

    def dense():
        for k, o in reward.objectives.items():
            e, ed = clf.output_errors(outs[k])
            eta = torch.cat([e, ed], -1)
            V = torch.einsum("bi,ij,bj->b", eta, P_full[k], eta)
            Vd = (V - V_prev[k]) / reward.cfg.dt
            c = o.cfg
            torch.exp(-V / c.sigma1**2) + torch.exp(-torch.relu(Vd + c.alpha * V) / c.sigma2**2)

    t_dense = median_time(dense, 30, 5)
    emit(
        "clf_reward_B4096",
        t_clf * 1e3,
        "ms",
        "same terms with dense eta^T P eta (einsum)",
        t_dense * 1e3,
    )
    fast = compiled(reward.terms, device="cpu", batch=B)
    t_fast = median_time(lambda: fast(outs, V_prev, has), 30, 5)
    emit("clf_reward_B4096_compiled", t_fast * 1e3, "ms", "clf_reward_B4096 eager", t_clf * 1e3)


def _model_with_frame_sites():
    spec = mujoco.MjSpec.from_file(str(g1.mjcf_path("g1.xml")))
    spec.meshdir = str(g1.mesh_dir())
    for side, name in enumerate(g1.SOLE_FRAMES):
        spec.body(g1.FOOT_BODIES[side]).add_site(name=name, pos=list(g1.SOLE_OFFSET_B))
    spec.body(g1.CAMERA_PARENT_BODY).add_site(name="camera", pos=list(g1.CAMERA_POS_TORSO))
    return spec.compile()


if __name__ == "__main__":
    main()
