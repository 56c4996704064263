"""The height scan: terrain heights on a yaw-aligned grid around the pelvis.

One definition for the training env's observation term and for a deployment that rebuilds the
observation from its own scene (or, on a robot, from its elevation map). Value per grid point
``(x_i, y_j)`` of the pelvis yaw frame::

    clip(z_pelvis - h(p_pelvis,xy + Rz(yaw) (x_i, y_j)) - offset_m, -clip_m, clip_m)
    x_i = (i - (nx - 1) / 2) spacing_m,  y_j = (j - (ny - 1) / 2) spacing_m,  x-major order

with ``h`` the terrain height under the point (bilinear on the height field). The raw heights
below the pelvis (:func:`heights_below`, no offset and no clip) are the training critic's
privileged scan on its own grid.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from torchref.exceptions import ConfigError
from torchref.terrain.heightfield import HeightField


class HeightScanSpec(NamedTuple):
    """Grid and value parameters of a height scan.

    The default is the public rough-terrain grid (legged_gym, Isaac Lab, mjlab's G1 task:
    17 x 11 points at 0.1 m, 1.6 m x 1.0 m). A named tuple, not a dataclass: training configs
    that hold it are stored through ``dataclasses.asdict``, which turns nested dataclasses into
    dicts.
    """

    size: tuple[int, int] = (17, 11)
    """Points along x (forward) and y (left)."""
    spacing_m: float = 0.1
    """Grid spacing (m)."""
    offset_m: float = 0.75
    """Subtracted from the pelvis height above each point (the nominal pelvis height), so flat
    ground under a standing G1 reads about 0 (m)."""
    clip_m: float = 1.0
    """Clip of the value (m): a drop or a wall beyond it reads as +-clip."""

    @property
    def num_points(self) -> int:
        """Number of grid points ``nx * ny``."""
        return int(self.size[0]) * int(self.size[1])

    def validate(self) -> HeightScanSpec:
        """Raise :class:`ConfigError` for an empty grid or non-positive lengths; return self."""
        nx, ny = self.size
        if nx < 1 or ny < 1 or not self.spacing_m > 0 or not self.clip_m > 0:
            raise ConfigError(f"height scan needs a non-empty grid and spacing, clip > 0: {self}")
        return self

    def to_dict(self) -> dict:
        """JSON-ready parameters (for a policy sidecar)."""
        return {"size": [int(v) for v in self.size], "spacing_m": float(self.spacing_m),
                "offset_m": float(self.offset_m), "clip_m": float(self.clip_m)}  # fmt: skip

    @classmethod
    def from_dict(cls, d: dict) -> HeightScanSpec:
        """The spec of :meth:`to_dict`'s output, validated.

        Raises:
            ConfigError: A missing or non-numeric entry, an empty grid or non-positive lengths.
        """
        try:
            nx, ny = (int(v) for v in d["size"])
            spec = cls((nx, ny), float(d["spacing_m"]), float(d["offset_m"]), float(d["clip_m"]))
        except (KeyError, TypeError, ValueError) as err:
            msg = f"a height scan needs size, spacing_m, offset_m, clip_m: {err}"
            raise ConfigError(msg) from err
        return spec.validate()


def grid_points_b(size: tuple[int, int], spacing: float, device=None,
                  dtype=torch.float32) -> torch.Tensor:  # fmt: skip
    """A grid of ``size`` points at ``spacing`` in the pelvis yaw frame, centred on the pelvis,
    x-major. Shape: (nx * ny, 2)."""
    nx, ny = size
    xs = (torch.arange(nx, device=device, dtype=dtype) - (nx - 1) / 2) * spacing
    ys = (torch.arange(ny, device=device, dtype=dtype) - (ny - 1) / 2) * spacing
    gx, gy = torch.meshgrid(xs, ys, indexing="ij")
    return torch.stack([gx.reshape(-1), gy.reshape(-1)], dim=-1)


def scan_points_b(spec: HeightScanSpec, device=None, dtype=torch.float32) -> torch.Tensor:
    """The grid of ``spec`` (:func:`grid_points_b`). Shape: (nx * ny, 2)."""
    return grid_points_b(spec.size, spec.spacing_m, device, dtype)


def heights_below(
    heightfield: HeightField | None,
    base_pos_w: torch.Tensor,
    base_yaw_w: torch.Tensor,
    points_b: torch.Tensor,
) -> torch.Tensor:
    """``z_pelvis - h`` at yaw-frame points around B pelvis poses (no offset, no clip).

    Args:
        heightfield: The terrain (None: the plane z = 0).
        base_pos_w: Pelvis positions. Shape: (B, 3).
        base_yaw_w: Pelvis yaws (rad). Shape: (B,).
        points_b: Points in the pelvis yaw frame. Shape: (N, 2).

    Returns:
        Shape: (B, N).
    """
    B, N = base_pos_w.shape[0], points_b.shape[0]
    c, s = base_yaw_w.cos()[:, None], base_yaw_w.sin()[:, None]
    px, py = points_b[None, :, 0], points_b[None, :, 1]
    xy = torch.stack([c * px - s * py, s * px + c * py], dim=-1) + base_pos_w[:, None, :2]
    if heightfield is None:
        h = torch.zeros(B, N, dtype=base_pos_w.dtype, device=base_pos_w.device)
    else:
        h = heightfield.height_at(xy.reshape(-1, 2)).reshape(B, N)
    return base_pos_w[:, 2:3] - h


def height_scan(
    heightfield: HeightField | None,
    base_pos_w: torch.Tensor,
    base_yaw_w: torch.Tensor,
    spec: HeightScanSpec,
) -> torch.Tensor:
    """The height scan of B pelvis poses (module docstring).

    Args:
        heightfield: The terrain (None: the plane z = 0).
        base_pos_w: Pelvis positions. Shape: (B, 3).
        base_yaw_w: Pelvis yaws (rad). Shape: (B,).
        spec: Grid and value parameters.

    Returns:
        Shape: (B, nx * ny).
    """
    pts = scan_points_b(spec, base_pos_w.device, base_pos_w.dtype)
    below = heights_below(heightfield, base_pos_w, base_yaw_w, pts)
    return (below - spec.offset_m).clamp(-spec.clip_m, spec.clip_m)
