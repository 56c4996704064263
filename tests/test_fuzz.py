"""Fuzzed public boundaries: finite input gives a finite output or a typed project error.

Each property draws arbitrary (also hostile) finite values for one public entry point and
accepts exactly two outcomes: every returned array finite, or a
:class:`~torchref.exceptions.TorchRefError`. Anything else (NaN/inf from finite input, an
untyped exception) fails. ``FUZZ_EXAMPLES`` sets the examples per property (default 25, which
keeps the file well under a minute on 2 cores; long runs use thousands).
"""

from __future__ import annotations

import functools
import math
import os

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from torchref.exceptions import TorchRefError

EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "25"))
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    derandomize=True,  # CI reproducible; long runs set FUZZ_SEED via hypothesis' own knobs
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)

# Finite floats across many magnitudes, the values hostile users try first.
anyf = st.floats(allow_nan=False, allow_infinity=False, width=64)
magnitudes = st.sampled_from([0.0, 1e-300, 1e-30, 1e-9, 1e-3, 0.1, 0.5, 1.0, 3.0, 1e3, 1e9, 1e300])
signed = st.builds(lambda m, s: m * s, magnitudes, st.sampled_from([-1.0, 1.0])) | anyf


def _all_finite(*arrays) -> bool:
    for a in arrays:
        a = a.detach().cpu().numpy() if isinstance(a, torch.Tensor) else np.asarray(a)
        if a.dtype.kind in "fc" and not np.isfinite(a).all():
            return False
    return True


def _finite_or_typed(fn):
    """``fn()``'s arrays, asserted finite; a TorchRefError is an accepted outcome."""
    try:
        out = fn()
    except TorchRefError:
        return None
    outs = out if isinstance(out, tuple) else (out,)
    assert _all_finite(*outs), f"non-finite output from finite input: {outs}"
    return out


@FUZZ
@given(z0=signed, T=signed, g=signed, u=st.lists(signed, min_size=1, max_size=4))
def test_lip_orbits(z0, T, g, u):
    from torchref.lip import LIP

    def run():
        lip = LIP(z0, T, g)
        ut = torch.tensor(u, dtype=torch.float64)
        if not bool((ut.abs() < 1e3).all()):
            return ()  # step lengths of kilometres: outside what the orbit is asked for
        return lip.sagittal_orbit(ut), *lip.lateral_orbit(ut, -ut)

    _finite_or_typed(run)


@FUZZ
@given(
    cmd=st.lists(signed, min_size=3, max_size=3),
    phase=signed,
    yaw=signed,
    T=signed,
    z0=signed,
    left=st.booleans(),
)
def test_checked_flat_reference(cmd, phase, yaw, T, z0, left):
    from torchref.gait import GaitState
    from torchref.reference import ReferenceConfig, flat_reference

    def run():
        cfg = ReferenceConfig(T=T, z0=z0)
        gait = GaitState.standing(1, cfg, stance_left=torch.tensor([left]))
        gait.phase_time[:] = max(-1e30, min(1e30, phase))  # float32-representable
        gait.stance_yaw_w[:] = math.fmod(yaw, 1e6)
        ref = flat_reference(torch.tensor([cmd], dtype=torch.float32), gait, cfg, check=True)
        return ref.com_pos_w, ref.swing_pos_w, ref.com_vel_w, ref.arm_pitch

    _finite_or_typed(run)


@FUZZ
@given(quat=st.lists(signed, min_size=4, max_size=4), pos=st.lists(signed, min_size=3, max_size=3))
def test_checked_kinematics(quat, pos):
    kin = _kinematics()

    def run():
        qpos = kin.default_qpos.clone().reshape(1, 36)
        qpos[0, 3:7] = torch.tensor(quat, dtype=qpos.dtype)
        qpos[0, 0:3] = torch.tensor(pos, dtype=qpos.dtype).clamp(-1e6, 1e6)
        return tuple(kin.forward(qpos).values()) + (kin.com(qpos),)

    _finite_or_typed(run)


@functools.cache
def _kinematics():
    """One model for every example (hypothesis runs a test body many times per fixture)."""
    from torchref.kinematics import G1Kinematics

    return G1Kinematics(dtype=torch.float64)


@FUZZ
@given(
    center=st.lists(signed, min_size=2, max_size=2),
    axes=st.lists(signed, min_size=2, max_size=2),
    angle=signed,
    goal=st.lists(st.floats(-50, 50), min_size=3, max_size=3),
)
def test_nav_mpc_plans_are_finite(center, axes, angle, goal):
    from planners import NavMPC
    from planners.obstacles import Ellipse

    def run():
        nav = NavMPC([Ellipse(tuple(center), tuple(axes), angle)])
        plan = nav.solve(np.zeros(3), np.asarray(goal))
        return plan.z, plan.v

    _finite_or_typed(run)


@FUZZ
@given(
    v=st.lists(signed, min_size=6, max_size=6),
    gains=st.lists(signed, min_size=2, max_size=2),
)
def test_tracking_config(v, gains):
    from planners.tracking import TrackingConfig

    def run():
        cfg = TrackingConfig(
            k_xy=gains[0], k_theta=gains[1], v_min=tuple(v[:3]), v_max=tuple(v[3:])
        )
        return np.array([cfg.k_xy, cfg.k_theta, *cfg.v_min, *cfg.v_max])

    _finite_or_typed(run)


@FUZZ
@given(vals=st.lists(signed, min_size=6, max_size=6))
def test_camera_config(vals):
    from torchref.render.camera import PinholeCameraConfig

    def run():
        fx, fy, cx, cy, near, far = vals
        c = PinholeCameraConfig(fx=fx, fy=fy, cx=cx, cy=cy, near=near, far=far)
        return np.array([c.fx, c.fy, c.cx, c.cy, c.near, c.far])

    _finite_or_typed(run)


@FUZZ
@given(cell=signed, reach=signed)
def test_index_config(cell, reach):
    from torchref.terrain.index import IndexConfig

    _finite_or_typed(lambda: np.array([IndexConfig(cell_m=cell, reach_m=reach).cell_m]))


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_configs_are_refused(bad):
    from planners.tracking import TrackingConfig
    from torchref.exceptions import ConfigError
    from torchref.reference import ReferenceConfig

    for make in (
        lambda: ReferenceConfig(T=bad),
        lambda: ReferenceConfig(cmd_max=(bad, 0.4, 1.0)),
        lambda: TrackingConfig(v_max=(bad, 0.2, 0.8)),
    ):
        with pytest.raises(ConfigError):
            make()
