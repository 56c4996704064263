"""Fuzzed public boundaries: finite input gives a finite output or a typed project error.

Each property draws arbitrary (also hostile) finite values for one public entry point and
accepts exactly two outcomes: every returned array finite, or a
:class:`~torchref.exceptions.TorchRefError`. Anything else (NaN/inf from finite input, an
untyped exception) fails. Where a property also injects a NaN, that input must be refused with a
typed error naming it.

Knobs (environment):

* ``FUZZ_EXAMPLES``: examples per property (default 25, which keeps the file well under a
  minute on 2 cores; long runs use thousands).
* ``FUZZ_REPORT=path.json``: at the end of the module, write the outcome counts per module
  (examples, finite outputs, typed errors, NaN, untyped, hangs, wall time) as JSON.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import json
import math
import os
import platform
import time

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from torchref.exceptions import TorchRefError

EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "25"))
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    derandomize=True,  # reproducible: the same examples for the same FUZZ_EXAMPLES
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
HANG_S = 30.0
"""One example running longer than this counts as a hang in the report (one that never returns
stops the run, which the report then lacks)."""

# Finite floats across many magnitudes, the values hostile users try first (float64 and float32
# denormals included).
anyf = st.floats(allow_nan=False, allow_infinity=False, width=64)
magnitudes = st.sampled_from(
    [0.0, 5e-324, 1e-310, 1e-300, 1e-40, 1e-30, 1e-9, 1e-3, 0.1, 0.5, 1.0, 3.0, 1e3, 1e9, 1e30,
     1e300, 1.7e308]
)  # fmt: skip
signed = st.builds(lambda m, s: m * s, magnitudes, st.sampled_from([-1.0, 1.0])) | anyf


def hostile_or(valid, hostile=signed):
    """``valid`` three times in four, else ``hostile``: most examples get past the config
    checks (and reach the computation) while every parameter is still hostile often."""
    return st.tuples(st.integers(0, 3), hostile, valid).map(lambda t: t[1] if t[0] == 0 else t[2])


# Everything that is not a number: what a malformed JSON file or a careless caller passes.
junk = st.one_of(
    st.none(),
    st.booleans(),
    st.text(max_size=4),
    st.integers(-(2**70), 2**70),
    st.floats(),  # NaN and inf included
    st.lists(st.floats(), max_size=4),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
)


# --- outcome bookkeeping ----------------------------------------------------------------

_COUNTS: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
_WALL_S: dict[str, float] = collections.defaultdict(float)
_MAX_EXAMPLE_S: dict[str, float] = collections.defaultdict(float)
OUTCOMES = ("finite", "typed_error", "nan", "untyped", "hang")
_PROPERTIES: dict[str, set] = collections.defaultdict(set)
_CURRENT = {"test": "", "xfail": False}  # the running test; a known failure's counts stay apart


def _record(module: str, outcome: str, seconds: float) -> None:
    if _CURRENT["xfail"]:
        module += " (xfail)"
    _PROPERTIES[module].add(_CURRENT["test"])
    _COUNTS[module][outcome] += 1
    _MAX_EXAMPLE_S[module] = max(_MAX_EXAMPLE_S[module], seconds)
    if seconds > HANG_S:
        _COUNTS[module]["hang"] += 1


@pytest.fixture(autouse=True)
def _time_per_module(request):
    """Charge each test's wall time to the modules its examples recorded outcomes for; a
    known failure's (xfail) outcomes are counted under ``"<module> (xfail)"``."""
    before = {m: sum(c.values()) for m, c in _COUNTS.items()}
    _CURRENT["test"] = request.node.name
    _CURRENT["xfail"] = request.node.get_closest_marker("xfail") is not None
    t0 = time.perf_counter()
    yield
    _CURRENT["xfail"] = False
    elapsed = time.perf_counter() - t0
    touched = [m for m, c in _COUNTS.items() if sum(c.values()) != before.get(m, 0)]
    for m in touched:
        _WALL_S[m] += elapsed / len(touched)


@pytest.fixture(scope="module", autouse=True)
def _write_report():
    """With ``FUZZ_REPORT`` set, write the per-module outcome counts after the last test."""
    t0 = time.perf_counter()
    yield
    path = os.environ.get("FUZZ_REPORT")
    if not path:
        return
    modules = {
        m: {
            "properties": sorted(_PROPERTIES[m]),
            "examples": sum(v for k, v in c.items() if k != "hang"),
            **{k: int(c.get(k, 0)) for k in OUTCOMES},
            "wall_s": round(_WALL_S[m], 1),
            "max_example_s": round(_MAX_EXAMPLE_S[m], 3),
        }
        for m, c in sorted(_COUNTS.items())
    }
    report = {
        "examples_per_property": EXAMPLES,
        "total_wall_s": round(time.perf_counter() - t0, 1),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}",
        "modules": modules,
    }
    with open(path, "w") as f:
        json.dump(report, f, indent=1)


def _leaves(x):
    """Every array-like leaf of nested tuples, lists, dicts and dataclasses."""
    if isinstance(x, (torch.Tensor, np.ndarray, float, int)):
        yield x
    elif isinstance(x, dict):
        for v in x.values():
            yield from _leaves(v)
    elif isinstance(x, (tuple, list)):
        for v in x:
            yield from _leaves(v)
    elif dataclasses.is_dataclass(x) and not isinstance(x, type):
        for f in dataclasses.fields(x):
            yield from _leaves(getattr(x, f.name))


def _all_finite(*arrays) -> bool:
    for a in _leaves(arrays):
        a = a.detach().cpu().numpy() if isinstance(a, torch.Tensor) else np.asarray(a)
        if a.dtype.kind in "fc" and not np.isfinite(a).all():
            return False
    return True


def _finite_or_typed(fn, module: str, *, refuse=None, strict: bool = False):
    """``fn()``'s arrays, asserted finite; a TorchRefError is an accepted outcome.

    Args:
        fn: The call under test.
        module: Module the outcome is counted for.
        refuse: ``(error_type, name)`` when the input holds an injected NaN (or another single
            fault): ``fn`` must raise a TorchRefError, and where that is an ``error_type`` its
            message must contain ``name``. Another typed error is accepted (another drawn
            argument may be invalid too) unless ``strict``.
        strict: With ``refuse``, the error must be an ``error_type``.
    """
    t0 = time.perf_counter()
    try:
        out = fn()
    except TorchRefError as err:
        _record(module, "typed_error", time.perf_counter() - t0)
        if refuse is not None:
            error_type, name = refuse
            if strict:
                assert isinstance(err, error_type), f"expected {error_type.__name__}: {err!r}"
            if isinstance(err, error_type):
                assert name in str(err), f"error does not name {name!r}: {err}"
        return None
    except Exception:
        _record(module, "untyped", time.perf_counter() - t0)
        raise
    if refuse is not None:
        _record(module, "nan", time.perf_counter() - t0)
        raise AssertionError(f"an injected fault in {refuse[1]} was not refused: {out}")
    if not _all_finite(out):
        _record(module, "nan", time.perf_counter() - t0)
        raise AssertionError(f"non-finite output from finite input: {out}")
    _record(module, "finite", time.perf_counter() - t0)
    return out


def _tensor(values, dtype: torch.dtype) -> torch.Tensor:
    """``values`` as a tensor, clipped to ``dtype``'s range so the input stays finite there."""
    big = float(torch.finfo(dtype).max)
    return torch.tensor(np.clip(np.asarray(values, dtype=np.float64), -big, big), dtype=dtype)


@functools.cache
def _kinematics(dtype: torch.dtype = torch.float64):
    """One model per dtype for every example (hypothesis runs a test body many times)."""
    from torchref.kinematics import G1Kinematics

    return G1Kinematics(dtype=dtype)


# --- torchref.lip -----------------------------------------------------------------------


# Each parameter also from its valid range, so that most examples get past the config checks.
z0_any = hostile_or(st.floats(0.3, 1.5))
T_any = hostile_or(st.floats(0.05, 5.0))
g_any = hostile_or(st.floats(1.0, 30.0))


@FUZZ
@given(
    z0=z0_any,
    T=T_any,
    g=g_any,
    kind=hostile_or(
        st.sampled_from(["float", "tensor64", "tensor32"]), st.sampled_from(["int_tensor", "int"])
    ),
    # Step lengths the orbit is asked for (|u| < 1 km); the LIP parameters are unbounded.
    u=st.lists(st.floats(-1e3, 1e3), min_size=1, max_size=4),
    u_int=hostile_or(st.just(False), st.just(True)),
)
def test_lip_orbits(z0, T, g, kind, u, u_int):
    from torchref.lip import LIP

    def param(v):
        if kind == "tensor64":
            return torch.tensor(v, dtype=torch.float64)
        if kind == "tensor32":
            return _tensor(v, torch.float32)
        if kind == "int_tensor":
            return torch.tensor(int(max(-1e15, min(1e15, v))))
        if kind == "int":
            return int(max(-1e15, min(1e15, v)))
        return v

    def run():
        lip = LIP(param(z0), param(T), param(g))
        ut = torch.tensor(u, dtype=torch.float64)
        if u_int:
            ut = ut.long()
        x1, x2 = lip.lateral_orbit(ut, -ut)
        t = torch.rand(len(u), dtype=torch.float64) * float(T)  # within the step
        return lip.sagittal_orbit(ut), x1, x2, lip.flow(x1, t), lip.step_matrices()

    _finite_or_typed(run, "torchref.lip")


# --- torchref.reference -----------------------------------------------------------------


@FUZZ
@given(
    cmd=st.lists(hostile_or(st.floats(-2.0, 2.0)), min_size=3, max_size=3),
    phase=hostile_or(st.floats(0.0, 1.0)),
    yaw=hostile_or(st.floats(-10.0, 10.0)),
    swing_yaw=hostile_or(st.floats(-10.0, 10.0)),
    T=T_any,
    z0=z0_any,
    feet=st.none() | st.lists(hostile_or(st.floats(-10, 10)), min_size=6, max_size=6),
    left=st.booleans(),
    dtype=st.sampled_from([torch.float32, torch.float64]),
)
def test_checked_flat_reference(cmd, phase, yaw, swing_yaw, T, z0, feet, left, dtype):
    from torchref.gait import GaitState
    from torchref.reference import ReferenceConfig, flat_reference

    def run():
        cfg = ReferenceConfig(T=T, z0=z0)
        gait = GaitState.standing(1, cfg, stance_left=torch.tensor([left]), dtype=dtype)
        gait = dataclasses.replace(
            gait,
            phase_time=_tensor([phase], dtype),
            stance_yaw_w=_tensor([yaw], dtype),
            swing_start_yaw_w=_tensor([swing_yaw], dtype),
        )
        if feet is not None:
            gait = dataclasses.replace(
                gait,
                stance_pos_w=_tensor([feet[:3]], dtype),
                swing_start_pos_w=_tensor([feet[3:]], dtype),
            )
        return flat_reference(_tensor([cmd], dtype), gait, cfg, check=True)

    _finite_or_typed(run, "torchref.reference")


GAIT_FIELDS = (
    "phase_time",
    "stance_left",
    "stance_pos_w",
    "stance_yaw_w",
    "swing_start_pos_w",
    "swing_start_yaw_w",
)


@FUZZ
@given(
    bad=st.sampled_from(("cmd",) + GAIT_FIELDS),
    how=st.sampled_from(["nan", "inf", "dtype", "int"]),
    B=st.integers(1, 3),
    consistent=st.booleans(),
)
def test_reference_refusals_name_the_argument(bad, how, B, consistent):
    """A NaN, an inf or a wrong dtype in one argument is refused with that argument's name."""
    from torchref.consistency import consistent_reference
    from torchref.exceptions import DTypeError, NonFiniteError
    from torchref.gait import GaitState
    from torchref.reference import ReferenceConfig, flat_reference

    cfg = ReferenceConfig()
    gait = GaitState.standing(B, cfg)
    args = {f: getattr(gait, f).clone() for f in GAIT_FIELDS}
    args["cmd"] = torch.zeros(B, 3)
    x = args[bad]
    if bad == "stance_left" and how in ("nan", "inf"):
        how = "dtype"  # a bool tensor holds no NaN: a float one is the mistake
    if how in ("nan", "inf"):
        x.view(-1)[-1] = math.nan if how == "nan" else -math.inf
    elif how == "dtype":
        x = x.double() if x.is_floating_point() else x.float()
    else:
        x = x.long()
    args[bad] = x
    cmd = args.pop("cmd")
    gait = GaitState(**args)
    if consistent:
        index = _terrain()[1]
        run = lambda: consistent_reference(cmd, gait, cfg, index, check=True)  # noqa: E731
    else:
        run = lambda: flat_reference(cmd, gait, cfg, check=True)  # noqa: E731
    name = bad if bad == "cmd" else f"gait.{bad}"
    error = NonFiniteError if how in ("nan", "inf") else DTypeError
    _finite_or_typed(run, "torchref.reference", refuse=(error, name), strict=True)


@FUZZ
@given(
    z0=z0_any,
    T=T_any,
    g=g_any,
    widths=st.lists(hostile_or(st.floats(0.0, 0.5)), min_size=4, max_size=4),
    vx_max=hostile_or(st.floats(0.1, 3.0)),
    cmd_min=st.lists(hostile_or(st.floats(-2.0, 0.0)), min_size=3, max_size=3),
    cmd_max=st.lists(hostile_or(st.floats(0.0, 2.0)), min_size=3, max_size=3),
)
def test_reference_config(z0, T, g, widths, vx_max, cmd_min, cmd_max):
    from torchref.gait import GaitState
    from torchref.reference import ReferenceConfig, flat_reference

    def run():
        cfg = ReferenceConfig(
            z0=z0,
            T=T,
            g=g,
            step_width=widths[0],
            swing_height=widths[1],
            com_amplitude=widths[2],
            arm_amplitude=widths[3],
            vx_max=vx_max,
            cmd_min=tuple(cmd_min),
            cmd_max=tuple(cmd_max),
        )
        gait = GaitState.standing(2, cfg, dtype=torch.float64)
        gait = dataclasses.replace(gait, phase_time=torch.tensor([0.0, 0.5 * cfg.T]).double())
        cmd = torch.tensor([cmd_min, cmd_max], dtype=torch.float64)
        return flat_reference(cmd, gait, cfg, check=True)

    _finite_or_typed(run, "torchref.reference")


# --- torchref.kinematics ----------------------------------------------------------------


@FUZZ
@given(
    quat=st.lists(signed, min_size=4, max_size=4),
    pos=st.lists(signed, min_size=3, max_size=3),
    joint=signed,
    joint_idx=st.integers(0, 28),
    qvel=st.lists(signed, min_size=1, max_size=35),
    dtype=st.sampled_from([torch.float64, torch.float32]),
)
def test_checked_kinematics(quat, pos, joint, joint_idx, qvel, dtype):
    """forward / jacobian / com / com_velocity / frame_velocities on any finite state (zero,
    denormal and huge quaternions included)."""
    kin = _kinematics(dtype)

    def run():
        qpos = kin.default_qpos.clone().reshape(1, 36)
        qpos[0, 3:7] = _tensor(quat, dtype)
        qpos[0, 0:3] = _tensor(pos, dtype)
        qpos[0, 7 + joint_idx] = _tensor(joint, dtype)
        v = _tensor((qvel * 35)[:35], dtype)[None]
        names = ["left_sole", "camera_optical"]
        return (
            kin.forward(qpos),
            kin.jacobian(qpos, names),
            kin.com(qpos),
            kin.com_velocity(qpos, v),
            kin.frame_velocities(qpos, v, names),
        )

    _finite_or_typed(run, "torchref.kinematics")


# --- torchref.clf -----------------------------------------------------------------------


@functools.cache
def _clf(dtype: torch.dtype):
    from torchref.clf import G1CLFReward, scaled_clf_config

    return G1CLFReward(scaled_clf_config(), dtype=dtype)


@FUZZ
@given(
    quat=st.lists(hostile_or(st.floats(-1.0, 1.0)), min_size=4, max_size=4),
    pos=st.lists(hostile_or(st.floats(-10.0, 10.0)), min_size=3, max_size=3),
    joint=hostile_or(st.floats(-3.0, 3.0)),
    joint_idx=st.integers(0, 28),
    qvel=st.lists(hostile_or(st.floats(-10.0, 10.0)), min_size=1, max_size=35),
    v_prev=st.lists(hostile_or(st.floats(0.0, 100.0)), min_size=3, max_size=3),
    has_prev=st.booleans(),
    com=st.booleans(),
    inject=hostile_or(st.none(), st.sampled_from(["qpos", "qvel", "V_prev"])),
    at=st.integers(0, 34),
    dtype=st.sampled_from([torch.float64, torch.float32]),
)
def test_clf_terms(quat, pos, joint, joint_idx, qvel, v_prev, has_prev, com, inject, at, dtype):
    """CLF path with check=True: a NaN in qpos, qvel or V_prev is refused by name; finite input
    gives finite outputs, terms and reward (or a typed error)."""
    from torchref.exceptions import NonFiniteError
    from torchref.g1_outputs import g1_objective_outputs
    from torchref.gait import GaitState
    from torchref.reference import ReferenceConfig, flat_reference

    kin, clf = _kinematics(dtype), _clf(dtype)
    cfg = ReferenceConfig()
    gait = GaitState.standing(1, cfg, dtype=dtype)
    ref = flat_reference(torch.tensor([[0.5, 0.1, 0.3]], dtype=dtype), gait, cfg)
    qpos = kin.default_qpos.clone().reshape(1, 36)
    qpos[0, 3:7] = _tensor(quat, dtype)
    qpos[0, 0:3] = _tensor(pos, dtype)
    qpos[0, 7 + joint_idx] = _tensor(joint, dtype)
    v = _tensor((qvel * 35)[:35], dtype)[None]
    V_prev = {n: _tensor([x], dtype) for n, x in zip(clf.objectives, v_prev)}
    refuse = None
    if inject == "qpos":
        qpos[0, at] = math.nan
        refuse = (NonFiniteError, "qpos")
    elif inject == "qvel":
        v[0, at] = math.nan
        refuse = (NonFiniteError, "qvel")
    elif inject == "V_prev":
        name = list(V_prev)[at % 3]
        V_prev[name][0] = math.nan
        refuse = (NonFiniteError, f"V_prev[{name!r}]")

    def run():
        outs = g1_objective_outputs(
            ref, kin, qpos, v, pelvis_position="com" if com else "pelvis", check=True
        )
        return outs, clf.terms(outs, V_prev, torch.tensor([has_prev]), check=True)

    _finite_or_typed(run, "torchref.clf", refuse=refuse)


# --- torchref.terrain and torchref.consistency ------------------------------------------


@functools.cache
def _terrain():
    """A small generated terrain (stairs, rough ground, stones: 3 x 1 sub-terrains of 4 m)."""
    from torchref.terrain.footholds import build_footholds
    from torchref.terrain.generator import TerrainConfig, TerrainType, generate
    from torchref.terrain.index import build_index

    T = TerrainType
    cfg = TerrainConfig(
        columns=(T.STAIRS_UP, T.ROUGH, T.STONES),
        num_levels=1,
        size_m=4.0,
        border_m=0.5,
        platform_m=1.0,
    )
    grid = generate(cfg)
    footholds = build_footholds(grid)
    return grid, build_index(footholds, grid.heightfield), footholds


@FUZZ
@given(
    cmd=st.lists(hostile_or(st.floats(-2.0, 2.0)), min_size=3, max_size=3),
    stance_xy=st.lists(hostile_or(st.floats(-2.0, 14.0)), min_size=2, max_size=2),
    yaw=hostile_or(st.floats(-10.0, 10.0)),
    swing_yaw=hostile_or(st.floats(-10.0, 10.0)),
    phase=hostile_or(st.floats(0.0, 0.4)),
    left=st.booleans(),
    modify=st.booleans(),
)
def test_checked_consistent_reference(cmd, stance_xy, yaw, swing_yaw, phase, left, modify):
    from torchref.consistency import ConsistencyConfig, consistent_reference
    from torchref.gait import GaitState
    from torchref.reference import ReferenceConfig

    grid, index, _ = _terrain()
    cfg = ReferenceConfig()

    def run():
        xy = _tensor([stance_xy], torch.float32)
        gait = GaitState.standing(
            1,
            cfg,
            base_xy_w=xy,
            base_yaw_w=_tensor([yaw], torch.float32),
            ground_z_w=grid.heightfield.height_at(xy),
            stance_left=torch.tensor([left]),
        )
        gait = dataclasses.replace(
            gait,
            phase_time=_tensor([phase], torch.float32),
            swing_start_yaw_w=_tensor([swing_yaw], torch.float32),
        )
        return consistent_reference(
            _tensor([cmd], torch.float32),
            gait,
            cfg,
            index,
            ConsistencyConfig(modify=modify),
            check=True,
        )

    _finite_or_typed(run, "torchref.consistency")


@FUZZ
@given(
    points=st.lists(
        st.tuples(hostile_or(st.floats(-2, 14)), hostile_or(st.floats(-2, 6))), max_size=4
    ),
    yaw=hostile_or(st.floats(-10.0, 10.0)),
    nan_at=st.none() | st.integers(0, 7),
    dtype=st.sampled_from([torch.float32, torch.float64]),
)
def test_foothold_projection(points, yaw, nan_at, dtype):
    """B = 0..4 points: the fast path never returns NaN (also for NaN points), the checked path
    gives a finite projection or a typed error."""
    index = _index_in(dtype)
    B = len(points)
    xy = _tensor(np.asarray(points, dtype=float).reshape(B, 2), dtype)
    if nan_at is not None and B:
        xy.view(-1)[nan_at % (2 * B)] = math.nan
    yaws = _tensor([yaw] * B, dtype)

    fast = index.project(xy, yaws)
    assert _all_finite(fast), f"fast-path projection of {xy} is not finite: {fast}"
    if nan_at is not None and B:
        from torchref.exceptions import NonFiniteError

        refuse = (NonFiniteError, "xy_w")
    else:
        refuse = None
    _finite_or_typed(lambda: index.project_checked(xy, yaws), "torchref.terrain", refuse=refuse)


@functools.cache
def _index_in(dtype):
    return _terrain()[1].to(dtype=dtype)


@FUZZ
@given(
    vertex=st.tuples(hostile_or(st.floats(-2.0, 14.0)), hostile_or(st.floats(-2.0, 6.0))),
    poly=st.integers(0, 10_000),
    corner=st.integers(0, 3),
    bad=hostile_or(st.none(), st.sampled_from([math.nan, math.inf, -math.inf])),
    plane=st.none() | st.lists(hostile_or(st.floats(-0.5, 0.5)), min_size=3, max_size=3),
    cell=hostile_or(st.floats(0.05, 1.0)),
    reach=hostile_or(st.floats(0.05, 1.0)),
)
def test_build_index(vertex, poly, corner, bad, plane, cell, reach):
    """Build an index from foothold polygons with one moved (or NaN) vertex, optionally a
    changed plane, and any cell size and reach; then project the map's corner."""
    from torchref.exceptions import NonFiniteError
    from torchref.terrain.index import IndexConfig, build_index

    grid, _, footholds = _terrain()
    v = footholds.vertices_xy_w.clone()
    p = poly % v.shape[0]
    v[p, corner] = _tensor(vertex, torch.float32)
    refuse = None
    if bad is not None:
        v[p, corner, 0] = bad
        refuse = (NonFiniteError, f"foothold polygon {p}")
    moved = dataclasses.replace(footholds, vertices_xy_w=v)
    if plane is not None:
        planes = moved.plane.clone()
        planes[p] = _tensor(plane, torch.float32)
        moved = dataclasses.replace(moved, plane=planes)

    def run():
        # cells of >= 5 cm keep a build cheap; smaller ones are IndexConfig's max_cells business
        cfg = IndexConfig(cell_m=max(cell, 0.05) if cell > 0 else cell, reach_m=reach)
        idx = build_index(moved, grid.heightfield, cfg)
        corner_xy = torch.stack([idx.origin_xy_w, idx.origin_xy_w + 3.0])
        return idx.candidates, idx.edge_table, idx.project(corner_xy, torch.zeros(2))

    _finite_or_typed(run, "torchref.terrain", refuse=refuse)


@FUZZ
@given(
    heights=st.lists(hostile_or(st.floats(-1.0, 1.0)), min_size=1, max_size=12),
    origin=st.lists(hostile_or(st.floats(-10.0, 10.0)), min_size=2, max_size=2),
    spacing=hostile_or(st.floats(0.01, 1.0)),
    points=st.lists(st.tuples(signed, signed), min_size=1, max_size=4),
    nan_at=st.none() | st.integers(0, 7),
    dtype=st.sampled_from([torch.float32, torch.float64]),
)
def test_heightfield_queries(heights, origin, spacing, points, nan_at, dtype):
    """HeightField: any finite heights, origin and spacing give a finite map or a typed error;
    the fast queries are finite for any points (NaN ones too), the checked one refuses them."""
    from torchref.exceptions import NonFiniteError
    from torchref.terrain.heightfield import HeightField

    B = len(points)
    xy = _tensor(np.asarray(points, dtype=float).reshape(B, 2), dtype)
    refuse = None
    if nan_at is not None:
        xy.view(-1)[nan_at % (2 * B)] = math.nan
        refuse = (NonFiniteError, "xy_w")

    def build():
        h = _tensor(np.resize(np.asarray(heights, dtype=float), (3, 4)), dtype)
        return HeightField.from_tensor(h, tuple(_tensor(origin, dtype).tolist()), spacing)

    hf = _finite_or_typed(build, "torchref.terrain")
    if hf is None:
        return

    def fast():
        return (
            hf.height_at(xy),
            hf.gradient_at(xy),
            hf.normal_at(xy),
            hf.height_and_normal_at(xy),
            hf.contains(xy),
            np.array(hf.bounds),
        )

    _finite_or_typed(fast, "torchref.terrain")
    _finite_or_typed(lambda: hf.height_at_checked(xy), "torchref.terrain", refuse=refuse)


@FUZZ
@given(cell=hostile_or(st.floats(0.05, 1.0)), reach=hostile_or(st.floats(0.05, 1.0)))
def test_index_config(cell, reach):
    from torchref.terrain.index import IndexConfig

    _finite_or_typed(
        lambda: np.array([IndexConfig(cell_m=cell, reach_m=reach).cell_m]), "torchref.terrain"
    )


TERRAIN_SIZES = ("size_m", "spacing", "border_m", "sub_border_m", "platform_m", "tread_m")
TERRAIN_RANGES = ("step_height_m", "slope", "rough_amplitude_m", "stone_size_m", "stone_gap_m")


@FUZZ
@given(
    sizes=st.lists(
        hostile_or(st.sampled_from([0.05, 0.1, 0.3, 0.5, 1.0, 2.0, 4.0, 8.0])),
        min_size=6,
        max_size=6,
    ),  # fmt: skip
    which=st.sets(st.sampled_from(TERRAIN_SIZES)),
    ranges=st.lists(
        st.tuples(hostile_or(st.floats(0.1, 0.6)), hostile_or(st.floats(0.1, 0.6))),
        min_size=5,
        max_size=5,
    ),
    which_ranges=st.sets(st.sampled_from(TERRAIN_RANGES)),
    depth=st.none() | hostile_or(st.floats(0.1, 1.0)),
    levels=st.integers(-1, 3) | st.integers(),
    patch=hostile_or(st.sampled_from([0.4, 0.2])),
)
def test_terrain_config(sizes, which, ranges, which_ranges, depth, levels, patch):
    """TerrainConfig with any sizes and ranges: a config or a typed error; accepted ones stay
    within max_samples, and small ones are generated (heights and origins finite)."""
    from torchref.terrain.generator import TerrainConfig, TerrainType, generate, grid_extent_m

    def run():
        kw = {k: v for k, v in zip(TERRAIN_SIZES, sizes) if k in which}
        kw.update({k: v for k, v in zip(TERRAIN_RANGES, ranges) if k in which_ranges})
        if depth is not None:
            kw["stone_depth_m"] = depth
        cfg = TerrainConfig(
            columns=(TerrainType.ROUGH, TerrainType.STONES, TerrainType.SLOPE_UP),
            num_levels=levels,
            rough_patch_m=patch,
            **kw,
        )
        ext = grid_extent_m(cfg)
        samples = (ext[0] / cfg.spacing + 1) * (ext[1] / cfg.spacing + 1)
        assert samples <= cfg.max_samples * (1 + 1e-9), f"{cfg} describes {samples} samples"
        if samples > 100_000:
            return np.array(ext)  # too large to generate per example; the config is checked
        grid = generate(cfg)
        return np.array(ext), grid.heightfield.heights, grid.origins_w

    _finite_or_typed(run, "torchref.terrain")


# --- torchref.render --------------------------------------------------------------------


@FUZZ
@given(
    vals=st.tuples(
        *(hostile_or(st.floats(1.0, 100.0)) for _ in range(2)),
        *(hostile_or(st.floats(-50.0, 50.0)) for _ in range(2)),
        hostile_or(st.floats(0.0, 0.5)),
        hostile_or(st.floats(1.0, 100.0)),
    )
)
def test_camera_config(vals):
    from torchref.render.camera import PinholeCameraConfig

    def run():
        fx, fy, cx, cy, near, far = vals
        c = PinholeCameraConfig(fx=fx, fy=fy, cx=cx, cy=cy, near=near, far=far)
        return np.array([c.fx, c.fy, c.cx, c.cy, c.near, c.far])

    _finite_or_typed(run, "torchref.render")


@functools.cache
def _scene():
    from torchref.render import DepthScene, PinholeCameraConfig

    grid = _terrain()[0]
    cam = PinholeCameraConfig(height=4, width=5, fx=4.0, fy=4.0, cx=2.5, cy=2.0, far=8.0)
    return DepthScene(camera=cam, terrain=grid.heightfield)


@FUZZ
@given(
    quat=st.lists(signed, min_size=4, max_size=4),
    pos=st.lists(hostile_or(st.floats(-3, 15)), min_size=3, max_size=3),
    raw=hostile_or(st.none(), st.lists(signed, min_size=9, max_size=9)),
    scale=st.none() | hostile_or(st.floats(0.5, 2.0)),
)
def test_depth_render(quat, pos, raw, scale):
    """DepthScene.render with any camera pose (a rotation from a quaternion, or a raw matrix)."""
    scene = _scene()

    def run():
        q = np.asarray(quat, dtype=float)
        big = np.abs(q).max()
        if raw is not None:
            R = torch.tensor(raw, dtype=torch.float64).reshape(3, 3)
        elif big > 0:
            q = q / big  # scaled first: the norm of 1e300 entries would overflow
            w, x, y, z = (q / np.linalg.norm(q)).tolist()
            R = torch.tensor(
                [
                    [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                    [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                    [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
                ],
                dtype=torch.float64,
            )
        else:
            R = torch.eye(3, dtype=torch.float64)
        T = torch.eye(4, dtype=torch.float64)
        T[:3, :3], T[:3, 3] = R, torch.tensor(pos, dtype=torch.float64)
        T = T[None].float()
        s = None if scale is None else _tensor([scale], torch.float32)
        return scene.render(T, intrinsics_scale=s)

    _finite_or_typed(run, "torchref.render")


# --- planners ---------------------------------------------------------------------------


@FUZZ
@given(
    center=st.lists(hostile_or(st.floats(-10.0, 10.0)), min_size=2, max_size=2),
    axes=st.lists(hostile_or(st.floats(0.1, 3.0)), min_size=2, max_size=2),
    angle=hostile_or(st.floats(-4.0, 4.0)),
    goal=st.lists(st.floats(-50, 50), min_size=3, max_size=3),
)
def test_nav_mpc_plans_are_finite(center, axes, angle, goal):
    from planners import NavMPC
    from planners.obstacles import Ellipse

    def run():
        nav = NavMPC([Ellipse(tuple(center), tuple(axes), angle)])
        plan = nav.solve(np.zeros(3), np.asarray(goal))
        return plan.z, plan.v

    _finite_or_typed(run, "planners.mpc")


@functools.cache
def _nav():
    from planners import NavMPC
    from planners.obstacles import Ellipse

    return NavMPC([Ellipse((2.0, 0.2), (0.5, 0.4))])


@FUZZ
@given(
    v=st.lists(hostile_or(st.floats(-1, 1)), min_size=1, max_size=75),
    z=st.lists(hostile_or(st.floats(-5, 5)), min_size=1, max_size=78),
    nan_at=st.none() | st.integers(0, 152),
    goal=st.lists(st.floats(-10, 10), min_size=3, max_size=3),
)
def test_nav_mpc_guess(v, z, nan_at, goal):
    """NavMPC.solve(guess=Plan(...)): a NaN guess is refused, any finite guess gives a finite
    plan or a typed error."""
    from planners import Plan
    from torchref.exceptions import NonFiniteError

    nav = _nav()
    N = nav.config.horizon
    va = np.resize(np.asarray(v, dtype=float), (N, 3))
    za = np.resize(np.asarray(z, dtype=float), (N + 1, 3))
    refuse = None
    if nan_at is not None:
        _inject_nan(va, za, nan_at)
        refuse = (NonFiniteError, "guess")
    guess = Plan(za, va, "solved", 0.0, 0.0, nav.config.dt, np.zeros(N), 0, "osqp")

    def run():
        plan = nav.solve(np.zeros(3), np.asarray(goal), guess=guess)
        return plan.z, plan.v, plan.cost, plan.slack

    _finite_or_typed(run, "planners.mpc", refuse=refuse)


@FUZZ
@given(
    v=st.tuples(
        *(hostile_or(st.floats(-1.0, -0.01)) for _ in range(3)),
        *(hostile_or(st.floats(0.01, 1.0)) for _ in range(3)),
    ),
    gains=st.lists(hostile_or(st.floats(0.0, 10.0)), min_size=2, max_size=2),
    taus=st.lists(hostile_or(st.floats(0.0, 5.0)), min_size=2, max_size=2),
    rate=st.none() | st.lists(hostile_or(st.floats(0.1, 10.0)), min_size=3, max_size=3),
    hz=hostile_or(st.floats(1.0, 100.0)),
    period=hostile_or(st.floats(0.1, 5.0)),
)
def test_tracking_config(v, gains, taus, rate, hz, period):
    from planners.tracking import TrackingConfig

    def run():
        cfg = TrackingConfig(
            k_xy=gains[0],
            k_theta=gains[1],
            v_min=tuple(v[:3]),
            v_max=tuple(v[3:]),
            feedback_tau_s=taus[0],
            command_tau_s=taus[1],
            max_rate=None if rate is None else tuple(rate),
            rate_hz=hz,
            replan_period_s=period,
        )
        return np.array([cfg.k_xy, cfg.k_theta, *cfg.v_min, *cfg.v_max])

    _finite_or_typed(run, "planners.tracking")


def _inject_nan(v: np.ndarray, z: np.ndarray, k: int) -> None:
    """A NaN at flat index ``k`` of ``v`` followed by ``z`` (wrapping around)."""
    k %= v.size + z.size
    (v.reshape(-1) if k < v.size else z.reshape(-1))[k if k < v.size else k - v.size] = math.nan


def _plan(z, v, dt, nan_at=None):
    from planners import Plan

    N = 5
    va = np.resize(np.asarray(v, dtype=float), (N, 3))
    za = np.resize(np.asarray(z, dtype=float), (N + 1, 3))
    if nan_at is not None:
        _inject_nan(va, za, nan_at)
    return Plan(za, va, "solved", 0.0, 0.0, dt, np.zeros(N), 0, "osqp")


@FUZZ
@given(
    z=st.lists(st.floats(-10, 10), min_size=1, max_size=18),
    v=st.lists(st.floats(-1, 1), min_size=1, max_size=15),
    times=st.lists(st.floats(-10, 100), min_size=1, max_size=6),
    pose=st.lists(st.floats(-100, 100), min_size=3, max_size=3),
    taus=st.lists(st.floats(0, 10), min_size=2, max_size=2),
    rate=st.none() | st.lists(st.floats(1e-3, 100), min_size=3, max_size=3),
    gains=st.lists(st.floats(0, 100), min_size=2, max_size=2),
    nan_at=st.none() | st.integers(0, 32),
)
def test_tracker_in_range(z, v, times, pose, taus, rate, gains, nan_at):
    """tracking_command and Tracker on plans, poses, times and gains of physical size: finite
    commands; a plan with a NaN is refused before it becomes a command."""
    from planners.tracking import PlanTrajectory, Tracker, TrackingConfig, tracking_command
    from torchref.exceptions import NonFiniteError

    plan = _plan(z, v, 0.4, nan_at)
    traj = PlanTrajectory(plan, 0.0)
    refuse = None
    if nan_at is not None:
        k = nan_at if nan_at < 15 else nan_at - 15  # flat index into v or z
        # the NaN only matters where the plan is read: refused there, finite elsewhere
        refuse = (NonFiniteError, "plan") if _plan_nan_read(k, nan_at < 15, times) else None

    def run():
        cfg = TrackingConfig(
            k_xy=gains[0],
            k_theta=gains[1],
            feedback_tau_s=taus[0],
            command_tau_s=taus[1],
            max_rate=None if rate is None else tuple(rate),
        )
        tracker = Tracker(cfg)
        cmds = [tracker(traj, t, pose) for t in sorted(times)]
        cmds += [tracking_command(traj, t, pose, cfg) for t in times]
        return np.array(cmds)

    _finite_or_typed(run, "planners.tracking", refuse=refuse)


def _plan_nan_read(k: int, in_v: bool, times) -> bool:
    """Whether a NaN at flat index ``k`` of the plan's v (5, 3) or z (6, 3) is read at one of
    ``times`` (plan dt 0.4 s from t0 = 0: ``z`` interpolated, ``v`` held, both clamped)."""
    row = k // 3
    for t in times:
        s = t / 0.4
        i = 0 if s <= 0 else (5 if s >= 5 else int(s))  # the plan step read at t
        if in_v and i < 5 and row == i:
            return True
        if not in_v and (row == i or (i < 5 and row == i + 1)):
            return True  # the interpolation reads z[i] and z[i + 1] (0 * NaN is NaN)
    return False


@FUZZ
@example([0.0], [0.0], 0.0, 0.0, [1.0], [0.0] * 3, [0.0] * 2, [1.0] * 2)
@example([0.0], [0.1], 0.4, 0.0, [-1e308, 1e308], [0.0] * 3, [0.0, 1.0], [1.0] * 2)
@given(
    z=st.lists(signed, min_size=1, max_size=18),
    v=st.lists(signed, min_size=1, max_size=15),
    dt=signed,
    t0=signed,
    times=st.lists(signed, min_size=1, max_size=4),
    pose=st.lists(signed, min_size=3, max_size=3),
    taus=st.lists(signed, min_size=2, max_size=2),
    gains=st.lists(signed, min_size=2, max_size=2),
)
def test_tracker_hostile(z, v, dt, t0, times, pose, taus, gains):
    """The tracker with any finite plan, plan step, times, pose and filters. The examples are
    what this property found (a ZeroDivisionError for a plan step of 0; a NaN command from
    calls 1e308 s apart with a command filter), fixed in planners.tracking."""
    from planners.tracking import PlanTrajectory, Tracker, TrackingConfig, tracking_command

    def run():
        cfg = TrackingConfig(
            k_xy=gains[0], k_theta=gains[1], feedback_tau_s=taus[0], command_tau_s=taus[1]
        )
        traj = PlanTrajectory(_plan(z, v, dt), t0)
        tracker = Tracker(cfg)
        cmds = [tracker(traj, t, pose) for t in times]
        cmds += [tracking_command(traj, t, pose, cfg) for t in times]
        return np.array(cmds)

    _finite_or_typed(run, "planners.tracking")


@FUZZ
@given(
    cmd=st.lists(st.lists(st.floats(-10, 10), min_size=3, max_size=3), max_size=8),
    period=st.floats(1e-3, 10.0),
    deadband=st.floats(0.0, 1.0),
    ndim=st.sampled_from([2, 1, 3]),
)
def test_command_smoothness_in_range(cmd, period, deadband, ndim):
    from planners.simulation import command_smoothness

    arr = np.asarray(cmd, dtype=float).reshape(len(cmd), 3)
    arr = arr.reshape(-1) if ndim == 1 else (arr[None] if ndim == 3 else arr)
    _finite_or_typed(lambda: command_smoothness(arr, period, deadband), "planners.simulation")


@FUZZ
@example([[0.0] * 3] * 2, 0.0, 0.05)
@example([[1.7e308, 0.0, 0.0], [-1.7e308, 0.0, 0.0]], 0.1, 0.05)
@given(
    cmd=st.lists(st.lists(signed, min_size=3, max_size=3), max_size=6),
    period=signed,
    deadband=signed,
)
def test_command_smoothness_hostile(cmd, period, deadband):
    """command_smoothness with commands, periods and deadbands of any size. The examples are
    what this property found (a ZeroDivisionError for a period of 0, an inf mean change for
    +-1.7e308 commands), fixed in planners.simulation."""
    from planners.simulation import command_smoothness

    arr = np.asarray(cmd, dtype=float).reshape(len(cmd), 3)
    _finite_or_typed(lambda: command_smoothness(arr, period, deadband), "planners.simulation")


_pose_like = st.lists(signed, max_size=4) | junk
_obstacle = st.one_of(
    st.fixed_dictionaries(
        {"type": st.just("ellipse"), "center": st.lists(signed, max_size=3) | junk,
         "semi_axes": st.lists(signed, max_size=3) | junk},
        optional={"angle": signed | junk},
    ),
    st.fixed_dictionaries(
        {"type": st.just("half_plane"), "normal": st.lists(signed, max_size=3) | junk,
         "offset": signed | junk},
    ),
    st.dictionaries(st.sampled_from(["type", "center", "normal", "offset"]), junk, max_size=3),
    junk,
)  # fmt: skip


# Course numbers a map can hold: positions of tens of metres, hostile ones from 0 and
# denormals to 10 km (larger overflow planners.course; see the hostile property below).
course_hostile = st.builds(
    lambda m, s: m * s,
    st.sampled_from([0.0, 5e-324, 1e-300, 1e-9, 1e-3, 0.5, 1.0, 3.0, 1e3, 1e4]),
    st.sampled_from([-1.0, 1.0]),
) | st.floats(-1e4, 1e4)
course_number = hostile_or(st.floats(-20.0, 20.0), course_hostile)
course_size = hostile_or(st.floats(0.05, 3.0), course_hostile)


def _numbers(n: int):
    return st.lists(course_number, min_size=n, max_size=n)


_course_obstacle = st.one_of(
    st.fixed_dictionaries(
        {"type": st.just("ellipse"), "center": _numbers(2),
         "semi_axes": st.lists(course_size, min_size=2, max_size=2)},
        optional={"angle": course_number},
    ),
    st.fixed_dictionaries(
        {"type": st.just("half_plane"), "normal": _numbers(2), "offset": course_number}
    ),
)  # fmt: skip


def _course_arrays(course) -> tuple:
    """Every number a loaded course holds, and each barrier at its start."""
    arrays = [course.start, course.waypoints, course.robot_radius]
    for ob in course.obstacles + course.raw_obstacles:
        arrays.append(np.asarray(ob.h(course.start[:2])))
    return tuple(arrays)


@FUZZ
@given(
    d=st.fixed_dictionaries(
        {
            "start": _numbers(3),
            "waypoints": st.lists(_numbers(3), max_size=3),
            "obstacles": st.lists(_course_obstacle, max_size=3),
        },
        optional={
            "format": hostile_or(st.just("torchref-course-1"), st.text(max_size=3)),
            "robot_radius": course_size,
        },
    ),
    drop=hostile_or(st.none(), st.sampled_from(["start", "waypoints", "obstacles"])),
)
def test_course_from_dict(d, drop):
    """course_from_dict on well-formed course dictionaries (poses of 3 numbers, centres and
    axes of 2; hostile numbers from 0 and denormals to 10 km) with missing keys: a hand-edited
    JSON course file."""
    from planners.course import course_from_dict

    d.pop(drop, None)

    _finite_or_typed(lambda: _course_arrays(course_from_dict(d)), "planners.course")


@FUZZ
@example({"start": {}, "waypoints": None, "obstacles": []})
@example({"start": "", "waypoints": None, "obstacles": None})
@example({"start": [0, 0, 0], "waypoints": [[], [0.0]], "obstacles": []})
@example(
    {
        "start": [6e307, 0.0, 0.0],
        "waypoints": [[0.0, 0.0, 0.0]],
        "obstacles": [{"type": "half_plane", "normal": [-3.0, 0.0], "offset": 0.0}],
    }
)
@given(
    d=st.fixed_dictionaries(
        {},
        optional={
            "format": st.just("torchref-course-1") | junk,
            "start": _pose_like,
            "waypoints": st.lists(_pose_like, max_size=3) | junk,
            "robot_radius": signed | junk,
            "obstacles": st.lists(_obstacle, max_size=3) | junk,
        },
    )
    | junk
)
def test_course_from_dict_hostile(d):
    """course_from_dict on malformed dictionaries (fields of any JSON type, ragged lists, no
    dict) and numbers up to 1.7e308. The examples are what this property found (TypeError and
    ValueError from np.asarray in _pose, an inf half-plane barrier 6e307 m out), fixed in
    planners.course and planners.obstacles."""
    from planners.course import course_from_dict

    _finite_or_typed(lambda: _course_arrays(course_from_dict(d)), "planners.course")


# --- non-finite configs -----------------------------------------------------------------


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_configs_are_refused(bad):
    from planners.tracking import TrackingConfig
    from torchref.exceptions import ConfigError
    from torchref.reference import ReferenceConfig
    from torchref.terrain.generator import TerrainConfig

    for make in (
        lambda: ReferenceConfig(T=bad),
        lambda: ReferenceConfig(cmd_max=(bad, 0.4, 1.0)),
        lambda: TrackingConfig(v_max=(bad, 0.2, 0.8)),
        lambda: TerrainConfig(size_m=bad),
        lambda: TerrainConfig(spacing=bad),
    ):
        with pytest.raises(ConfigError):
            make()
