"""Compile a :class:`~torchref.terrain.heightfield.HeightField` into MuJoCo as an ``hfield`` geom.

MuJoCo stores hfield elevations normalised to [0, 1] (it rescales user data by its own min and
max) and maps them to ``geom_z + data * size[2]``; the solid extends ``size[3]`` (the base) below
the geom origin. So the geom sits at the lowest height, ``size[2]`` is the height range, and the
hfield's x, y half-sizes are half the sampled extent, centred on the sampled rectangle. This
reproduces ``HeightField.height_at`` exactly (up to float32 storage of the normalised data).
"""

from __future__ import annotations

import mujoco
import numpy as np

from torchref.exceptions import TerrainError
from torchref.terrain.heightfield import HeightField

# MuJoCo rejects an hfield whose elevation range is zero; a flat terrain gets this nominal range
# (its normalised data are all zero, so the surface stays exactly at the flat height).
_MIN_RANGE_M = 1e-3


def add_heightfield(
    spec: mujoco.MjSpec,
    hf: HeightField,
    name: str = "terrain",
    base_m: float = 1.0,
    contype: int = 1,
    conaffinity: int = 1,
    friction: tuple[float, float, float] = (1.0, 0.005, 0.0001),
    rgba: tuple[float, float, float, float] = (0.55, 0.55, 0.6, 1.0),
) -> mujoco.MjsGeom:
    """Adds ``hf`` as an ``hfield`` asset plus a world geom to ``spec``.

    Args:
        spec: The MuJoCo spec to extend (modified in place).
        hf: The heightfield; any device and dtype (copied to float32 on the host).
        name: Name of the hfield asset and of the geom.
        base_m: Depth in metres of the solid base below the lowest sample (> 0).
        contype: Geom ``contype``; ``scene_mjx.xml``-style models need explicit bits or pairs.
        conaffinity: Geom ``conaffinity``.
        friction: Geom sliding, torsional, rolling friction.
        rgba: Geom colour.

    Returns:
        The added geom.

    Raises:
        TerrainError: ``base_m`` is not positive.
    """
    if not base_m > 0:
        raise TerrainError(f"base_m must be > 0, got {base_m}")
    h = hf.heights.detach().to("cpu", dtype=hf.heights.dtype).double().numpy()
    h_min, h_max = float(h.min()), float(h.max())
    span = h_max - h_min
    if span < _MIN_RANGE_M:
        data = np.zeros_like(h, dtype=np.float32)
        span = _MIN_RANGE_M
    else:
        data = ((h - h_min) / span).astype(np.float32)
    x0, y0, x1, y1 = hf.bounds
    field = spec.add_hfield()
    field.name = name
    field.nrow = hf.nrow
    field.ncol = hf.ncol
    field.size = [0.5 * (x1 - x0), 0.5 * (y1 - y0), span, float(base_m)]
    field.userdata = data.ravel().tolist()
    geom = spec.worldbody.add_geom()
    geom.name = name
    geom.type = mujoco.mjtGeom.mjGEOM_HFIELD
    geom.hfieldname = name
    geom.pos = [0.5 * (x0 + x1), 0.5 * (y0 + y1), h_min]
    geom.contype = contype
    geom.conaffinity = conaffinity
    geom.friction = list(friction)
    geom.rgba = list(rgba)
    return geom


def heightfield_model(
    hf: HeightField, name: str = "terrain", base_m: float = 1.0
) -> mujoco.MjModel:
    """Compiles a model holding only the terrain geom (for parity tests and ray queries).

    Args:
        hf: The heightfield.
        name: Asset and geom name.
        base_m: Depth of the solid base below the lowest sample.

    Returns:
        The compiled model.
    """
    spec = mujoco.MjSpec()
    add_heightfield(spec, hf, name=name, base_m=base_m)
    return spec.compile()


def ray_heights(model: mujoco.MjModel, xy_w: np.ndarray, z_start: float) -> np.ndarray:
    """Heights seen by ``mujoco.mj_ray`` cast straight down from ``z_start`` (for tests).

    Args:
        model: A compiled model (e.g. from :func:`heightfield_model`).
        xy_w: World x, y. Shape: (B, 2).
        z_start: Ray origin height, above every terrain point.

    Returns:
        Hit heights (NaN where the ray misses). Shape: (B,).
    """
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    down = np.array([0.0, 0.0, -1.0])
    gid = np.zeros(1, dtype=np.int32)
    out = np.full(len(xy_w), np.nan)
    for i, (x, y) in enumerate(np.asarray(xy_w, dtype=np.float64)):
        dist = mujoco.mj_ray(model, data, np.array([x, y, z_start]), down, None, 1, -1, gid)
        if dist >= 0:
            out[i] = z_start - dist
    return out
