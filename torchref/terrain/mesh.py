"""Triangle mesh of a heightfield, split exactly like MuJoCo's hfield (for viz and parity tests).

Each cell ``(r, c)`` becomes the triangles ``(r, c), (r, c+1), (r+1, c+1)`` and
``(r, c), (r+1, c+1), (r+1, c)`` (counter-clockwise seen from above, normals up), the diagonal
MuJoCo uses (checked with ``mj_ray`` in ``tests/test_terrain_heightfield.py``), so a ray cast
on this mesh hits the same surface the feet collide with.
"""

from __future__ import annotations

import numpy as np
import trimesh

from torchref.terrain.heightfield import HeightField


def heightfield_arrays(hf: HeightField) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and faces of the heightfield's top surface.

    Args:
        hf: The heightfield.

    Returns:
        ``(vertices (nrow * ncol, 3) float64, faces (2 (nrow-1)(ncol-1), 3) int64)``; vertex
        ``r * ncol + c`` is sample ``(r, c)``.
    """
    h = hf.heights.detach().cpu().double().numpy()
    nrow, ncol = h.shape
    x0, y0 = (float(v) for v in hf.origin_xy_w.tolist())
    xs = x0 + hf.spacing * np.arange(ncol)
    ys = y0 + hf.spacing * np.arange(nrow)
    gx, gy = np.meshgrid(xs, ys)
    vertices = np.stack([gx.ravel(), gy.ravel(), h.ravel()], axis=1)
    r, c = np.meshgrid(np.arange(nrow - 1), np.arange(ncol - 1), indexing="ij")
    i00 = (r * ncol + c).ravel()
    i01, i10, i11 = i00 + 1, i00 + ncol, i00 + ncol + 1
    lower = np.stack([i00, i01, i11], axis=1)
    upper = np.stack([i00, i11, i10], axis=1)
    faces = np.stack([lower, upper], axis=1).reshape(-1, 3)
    return vertices, faces


def heightfield_mesh(hf: HeightField) -> trimesh.Trimesh:
    """The heightfield's top surface as a trimesh (no processing, so vertices keep their order).

    Args:
        hf: The heightfield.

    Returns:
        The mesh.
    """
    vertices, faces = heightfield_arrays(hf)
    return trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
