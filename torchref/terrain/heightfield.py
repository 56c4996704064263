"""The one terrain geometry of torchref: a regular heightfield triangulated exactly like MuJoCo.

Every representation of a terrain is derived from one :class:`HeightField`: the MuJoCo ``hfield``
geom the feet collide with (:mod:`torchref.terrain.mujoco_terrain`), the torch height and normal
queries used by the references and rewards (this module), the depth camera's raycasts and the
trimesh mesh (:mod:`torchref.terrain.mesh`). They agree by construction because they read the same
``heights`` tensor and split each grid cell along the same diagonal.

Conventions (checked against MuJoCo 4.0.1 with ``mujoco.mj_ray`` in
``tests/test_terrain_heightfield.py``):

* ``heights[r, c]`` is the terrain height in metres at world
  ``(x, y) = origin_xy_w + spacing * (c, r)``: the row index runs along +y, the column index along
  +x (MuJoCo's ``hfield_data`` layout, row-major, first sample at the geom's (-x, -y) corner).
* Each cell ``[c, c+1] x [r, r+1]`` is split along the diagonal from sample ``(r, c)`` to sample
  ``(r+1, c+1)``. With fractional cell coordinates ``(fu, fv)`` (``fu`` along x) the lower-right
  triangle ``fu >= fv`` has corners ``(r, c), (r, c+1), (r+1, c+1)`` and the upper-left triangle
  ``(r, c), (r+1, c), (r+1, c+1)``; the height is linear on each triangle.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch

from torchref.exceptions import (
    DeviceError,
    DTypeError,
    NonFiniteError,
    OffMapError,
    ShapeError,
    TerrainError,
)

SPACING_RANGE_M = (1e-6, 1e6)
"""Sample spacings a :class:`HeightField` accepts (m): beyond them ``xy / spacing`` and the
slopes ``dz / spacing`` leave float32's range."""
MAX_HEIGHT_M = 1e6
"""Largest ``|height|`` a :class:`HeightField` accepts (m): differences of larger heights
overflow float32 slopes and NaN normals."""


@dataclass(frozen=True)
class HeightField:
    """A regular grid of terrain heights, world frame, triangulated like MuJoCo's ``hfield``.

    Attributes:
        heights: Terrain height in metres. Shape: (nrow, ncol); row index along +y, column
            index along +x. Floating point; CPU or CUDA.
        origin_xy_w: World x, y in metres of sample ``heights[0, 0]``. Shape: (2,); same device
            and dtype as ``heights``.
        spacing: Distance in metres between neighbouring samples, identical along x and y.
    """

    heights: torch.Tensor
    origin_xy_w: torch.Tensor
    spacing: float

    def __post_init__(self) -> None:
        h = self.heights
        if not isinstance(h, torch.Tensor) or h.dim() != 2 or h.shape[0] < 2 or h.shape[1] < 2:
            raise ShapeError(
                f"heights must be a (nrow>=2, ncol>=2) tensor, got {getattr(h, 'shape', type(h))}"
            )
        if not h.is_floating_point():
            raise DTypeError(f"heights must be floating point, got {h.dtype}")
        o = self.origin_xy_w
        if not isinstance(o, torch.Tensor) or o.shape != (2,):
            raise ShapeError(f"origin_xy_w must be a (2,) tensor, got {getattr(o, 'shape', o)}")
        if o.device != h.device or o.dtype != h.dtype:
            raise DTypeError("origin_xy_w must share heights' device and dtype")
        lo, hi = SPACING_RANGE_M
        if not lo <= float(self.spacing) <= hi:
            raise TerrainError(f"spacing must lie in [{lo}, {hi}] m, got {self.spacing}")
        if not bool(torch.isfinite(h).all()):
            raise NonFiniteError("heights must be finite")
        if h.numel() and float(h.abs().max()) > MAX_HEIGHT_M:
            raise TerrainError(
                f"heights must lie within +-{MAX_HEIGHT_M} m, got up to {float(h.abs().max()):.3g}"
            )
        if not bool(torch.isfinite(o).all()):
            raise NonFiniteError(f"origin_xy_w must be finite, got {o.tolist()}")
        if not all(math.isfinite(b) for b in self.bounds):
            raise TerrainError(
                f"origin_xy_w {o.tolist()} and spacing {self.spacing} put the map's far corner "
                "at infinity"
            )

    # --- construction and conversion ---------------------------------------------------------

    @classmethod
    def from_tensor(
        cls,
        heights: torch.Tensor,
        origin_xy_w: tuple[float, float] | torch.Tensor,
        spacing: float,
    ) -> HeightField:
        """Builds a heightfield, putting ``origin_xy_w`` on the device and dtype of ``heights``.

        Args:
            heights: Heights in metres. Shape: (nrow, ncol).
            origin_xy_w: World x, y of sample [0, 0]. Shape: (2,).
            spacing: Sample spacing in metres.
        """
        origin = torch.as_tensor(origin_xy_w, dtype=heights.dtype, device=heights.device)
        return cls(heights=heights, origin_xy_w=origin.reshape(-1), spacing=float(spacing))

    def to(
        self, device: torch.device | str | None = None, dtype: torch.dtype | None = None
    ) -> HeightField:
        """Returns a copy on ``device`` with floating dtype ``dtype`` (either may be None)."""
        return dataclasses.replace(
            self,
            heights=self.heights.to(device=device, dtype=dtype),
            origin_xy_w=self.origin_xy_w.to(device=device, dtype=dtype),
        )

    # --- geometry ----------------------------------------------------------------------------

    @property
    def nrow(self) -> int:
        """Number of samples along +y."""
        return int(self.heights.shape[0])

    @property
    def ncol(self) -> int:
        """Number of samples along +x."""
        return int(self.heights.shape[1])

    @property
    def device(self) -> torch.device:
        """Device of the height samples."""
        return self.heights.device

    @property
    def dtype(self) -> torch.dtype:
        """Floating dtype of the height samples."""
        return self.heights.dtype

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """World ``(x_min, y_min, x_max, y_max)`` in metres of the sampled rectangle (syncs)."""
        x0, y0 = (float(v) for v in self.origin_xy_w.tolist())
        return (
            x0,
            y0,
            x0 + self.spacing * (self.ncol - 1),
            y0 + self.spacing * (self.nrow - 1),
        )

    @property
    def size_xy(self) -> tuple[float, float]:
        """Extent ``(size_x, size_y)`` in metres."""
        return (self.spacing * (self.ncol - 1), self.spacing * (self.nrow - 1))

    def contains(self, xy_w: torch.Tensor) -> torch.Tensor:
        """Whether points are finite and inside the sampled rectangle (borders included).

        Args:
            xy_w: World x, y. Shape: (B, 2).

        Returns:
            Mask. Shape: (B,), bool.
        """
        uv = (xy_w - self.origin_xy_w) / self.spacing
        limit = torch.tensor([self.ncol - 1, self.nrow - 1], dtype=uv.dtype, device=uv.device)
        return ((uv >= 0) & (uv <= limit)).all(dim=-1)

    def _cell(self, xy_w: torch.Tensor):
        """Cell indices and in-cell fractions; off-map points (infinite ones too) clamp to the
        border, NaN to 0."""
        uv = (xy_w - self.origin_xy_w) / self.spacing
        uv = torch.nan_to_num(uv, nan=0.0)  # +-inf (far off the map) clamp to the border
        u = uv[:, 0].clamp(0.0, self.ncol - 1)
        v = uv[:, 1].clamp(0.0, self.nrow - 1)
        # Clamping the cell index to ncol-2 keeps the far border inside the last cell (fu = 1).
        c = u.floor().clamp(max=self.ncol - 2)
        r = v.floor().clamp(max=self.nrow - 2)
        return r.long(), c.long(), u - c, v - r

    def _corners(self, r: torch.Tensor, c: torch.Tensor):
        flat = self.heights.reshape(-1)
        i00 = r * self.ncol + c
        # index_select: the fastest 1-D gather on the CPU (advanced indexing is ~2x slower)
        return tuple(flat.index_select(0, i00 + o) for o in (0, 1, self.ncol, self.ncol + 1))

    def height_at(self, xy_w: torch.Tensor) -> torch.Tensor:
        """Terrain height on MuJoCo's triangles (fast path: no validation, no sync).

        Points off the map (infinitely far ones too) take the height at the nearest border
        point; NaN coordinates are treated as 0 (use :meth:`contains` to flag them, or
        :meth:`height_at_checked`). Differentiable in ``xy_w`` (piecewise linear) and in
        ``heights``.

        Args:
            xy_w: World x, y in metres. Shape: (B, 2).

        Returns:
            Heights in metres. Shape: (B,).
        """
        r, c, fu, fv = self._cell(xy_w)
        z00, z01, z10, z11 = self._corners(r, c)
        lower = fu >= fv
        z_lower = z00 + fu * (z01 - z00) + fv * (z11 - z01)
        z_upper = z00 + fv * (z10 - z00) + fu * (z11 - z10)
        return torch.where(lower, z_lower, z_upper)

    def gradient_at(self, xy_w: torch.Tensor) -> torch.Tensor:
        """Slope ``(dz/dx, dz/dy)`` of the triangle under each point (fast path).

        Args:
            xy_w: World x, y. Shape: (B, 2).

        Returns:
            Gradient. Shape: (B, 2).
        """
        r, c, fu, fv = self._cell(xy_w)
        z00, z01, z10, z11 = self._corners(r, c)
        lower = fu >= fv
        gx = torch.where(lower, z01 - z00, z11 - z10)
        gy = torch.where(lower, z11 - z01, z10 - z00)
        return torch.stack([gx, gy], dim=-1) / self.spacing

    def height_and_normal_at(self, xy_w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`height_at` and :meth:`normal_at` sharing one cell lookup (fast path).

        Args:
            xy_w: World x, y. Shape: (B, 2).

        Returns:
            ``(heights (B,), unit normals (B, 3))``.
        """
        r, c, fu, fv = self._cell(xy_w)
        z00, z01, z10, z11 = self._corners(r, c)
        lower = fu >= fv
        z = torch.where(
            lower,
            z00 + fu * (z01 - z00) + fv * (z11 - z01),
            z00 + fv * (z10 - z00) + fu * (z11 - z10),
        )
        gx = torch.where(lower, z01 - z00, z11 - z10) / self.spacing
        gy = torch.where(lower, z11 - z01, z10 - z00) / self.spacing
        n = torch.stack([-gx, -gy, torch.ones_like(gx)], dim=-1)
        return z, n / n.norm(dim=-1, keepdim=True)

    def normal_at(self, xy_w: torch.Tensor) -> torch.Tensor:
        """Upward unit normal of the triangle under each point (fast path).

        Args:
            xy_w: World x, y. Shape: (B, 2).

        Returns:
            Unit normals, world frame. Shape: (B, 3).
        """
        g = self.gradient_at(xy_w)
        n = torch.cat([-g, torch.ones_like(g[:, :1])], dim=-1)
        return n / n.norm(dim=-1, keepdim=True)

    def height_at_checked(self, xy_w: torch.Tensor) -> torch.Tensor:
        """Like :meth:`height_at`, but validates the input (syncs).

        Raises:
            ShapeError: ``xy_w`` is not (B, 2).
            DeviceError: ``xy_w`` is on another device.
            NonFiniteError: ``xy_w`` holds NaN or inf.
            OffMapError: a point lies outside the sampled rectangle.
        """
        self._check_points(xy_w, "xy_w")
        return self.height_at(xy_w)

    def _check_points(self, xy_w: torch.Tensor, name: str) -> None:
        if not isinstance(xy_w, torch.Tensor) or xy_w.dim() != 2 or xy_w.shape[-1] != 2:
            raise ShapeError(f"{name} must have shape (B, 2), got {getattr(xy_w, 'shape', None)}")
        if xy_w.device != self.device:
            raise DeviceError(f"{name} is on {xy_w.device}, the heightfield on {self.device}")
        if not bool(torch.isfinite(xy_w).all()):
            raise NonFiniteError(f"{name} holds NaN or inf")
        if not bool(self.contains(xy_w).all()):
            raise OffMapError(f"{name} has points outside the heightfield bounds {self.bounds}")
