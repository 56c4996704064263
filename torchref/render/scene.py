"""The depth camera: nearest hit over the terrain and the robot's own links, as Z-depth.

``DepthScene.render`` (checked: validates, syncs) and ``DepthScene.render_unchecked`` (fast path)
produce a ``(B, 1, H, W)`` Z-depth image per env. Pixels whose ray hits nothing within
``camera.far`` get ``camera.miss_value`` (default ``far``); hits nearer than ``camera.near`` are
clipped up to it. The terrain is cast first, so the links are only intersected on the part of a
ray in front of the terrain hit (rays occluded by the ground never reach the triangle test).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from torchref.exceptions import ConfigError, DeviceError, NonFiniteError, RangeError, ShapeError
from torchref.render.camera import (
    PinholeCameraConfig,
    camera_poses_w,
    camera_rays_w,
    pixel_directions_c,
)
from torchref.render.heightfield_raycast import (
    HeightfieldGrid,
    build_heightfield_grid,
    raycast_heightfield,
)
from torchref.render.mesh_raycast import LinkMeshes, raycast_links
from torchref.validation import check_tensor


@dataclass(frozen=True)
class RaycastConfig:
    """Tuning of the ray casters (results do not depend on it, only speed and memory).

    Attributes:
        max_iters: Heightfield iterations per ray (each: one exact cell test plus one skip).
        compact_every: Drop finished rays every this many iterations (host sync); 0 never
            (fixed work, CUDA-graph friendly); None: 4 on CPU, 0 on CUDA.
        skip_radii: Four increasing neighbourhood radii (cells) of the empty-space skip tables.
        link_chunk: Candidate rays per link-triangle GEMM (bounds memory).
        compiled: Run the heightfield iteration through ``torch.compile`` (one-off compile).
    """

    max_iters: int = 96
    compact_every: int | None = None
    skip_radii: tuple[int, int, int, int] = (1, 3, 8, 24)
    link_chunk: int = 4096
    compiled: bool = False

    def __post_init__(self) -> None:
        if self.max_iters < 1:
            raise ConfigError(f"max_iters must be >= 1, got {self.max_iters}")
        if self.compact_every is not None and self.compact_every < 0:
            raise ConfigError(f"compact_every must be >= 0 or None, got {self.compact_every}")
        if self.link_chunk < 1:
            raise ConfigError(f"link_chunk must be >= 1, got {self.link_chunk}")


@dataclass
class DepthScene:
    """A depth camera looking at a heightfield terrain and the robot's own links.

    Attributes:
        camera: Pinhole camera, range limits and mount.
        terrain: The terrain, a ``torchref.terrain.heightfield.HeightField`` or a prepared
            :class:`HeightfieldGrid`; None for links only.
        links: Self-scan link meshes (e.g. ``load_g1_link_meshes()``); None for terrain only.
        raycast: Ray caster tuning.
    """

    camera: PinholeCameraConfig = field(default_factory=PinholeCameraConfig)
    terrain: object | None = None
    links: LinkMeshes | None = None
    raycast: RaycastConfig = field(default_factory=RaycastConfig)

    def __post_init__(self) -> None:
        t = self.terrain
        if t is not None and not isinstance(t, HeightfieldGrid):
            if not all(hasattr(t, a) for a in ("heights", "origin_xy_w", "spacing")):
                raise ConfigError(
                    "terrain must be a HeightField (heights, origin_xy_w, spacing) or a "
                    f"HeightfieldGrid, got {type(t).__name__}"
                )
            t = build_heightfield_grid(
                t.heights, t.origin_xy_w, t.spacing, skip_radii=self.raycast.skip_radii
            )
        self.grid: HeightfieldGrid | None = t

    # --- fast path ---------------------------------------------------------------------------

    def cast_rays(
        self,
        origins_w: torch.Tensor,
        dirs_w: torch.Tensor,
        T_wl: torch.Tensor | None = None,
        t_max: float | None = None,
    ) -> torch.Tensor:
        """Nearest hit parameter over terrain and links (unchecked; inf where none).

        Args:
            origins_w: Ray origins, world frame. Shape: (B, N, 3).
            dirs_w: Ray directions, world frame. Shape: (B, N, 3).
            T_wl: Link poses in the order of ``links.names``. Shape: (B, L, 4, 4).
            t_max: Largest parameter (default ``camera.far``).

        Returns:
            Hit parameter (Z-depth for camera rays). Shape: (B, N).
        """
        B, N = origins_w.shape[:2]
        t_max = self.camera.far if t_max is None else t_max
        t = torch.full((B, N), float("inf"), dtype=origins_w.dtype, device=origins_w.device)
        if self.grid is not None:
            rc = self.raycast
            t = raycast_heightfield(
                self.grid,
                origins_w.reshape(-1, 3),
                dirs_w.reshape(-1, 3),
                t_max,
                max_iters=rc.max_iters,
                compact_every=rc.compact_every,
                compiled=rc.compiled,
            ).view(B, N)
        if self.links is not None and T_wl is not None:
            bound = torch.clamp(t, max=t_max)
            t_links = raycast_links(
                self.links, T_wl, origins_w, dirs_w, bound, chunk=self.raycast.link_chunk
            )
            t = torch.minimum(t, t_links)
        return t

    def render_unchecked(
        self,
        T_wc: torch.Tensor,
        T_wl: torch.Tensor | None = None,
        intrinsics_scale: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Z-depth images for camera poses (fast path: no validation, no host sync on CUDA
        except the link culling's compaction).

        Non-finite poses give ``miss_value`` pixels, never NaN.

        Args:
            T_wc: Camera (optical frame) poses, world frame. Shape: (B, 4, 4).
            T_wl: Link poses in the order of ``links.names``. Shape: (B, L, 4, 4).
            intrinsics_scale: Per-env intrinsics factors. Shape: (B,) or (B, 4), or None.

        Returns:
            Z-depth in metres. Shape: (B, 1, H, W).
        """
        cam = self.camera
        dirs_c = pixel_directions_c(cam, intrinsics_scale, dtype=T_wc.dtype, device=T_wc.device)
        o, d = camera_rays_w(T_wc, dirs_c)
        t = self.cast_rays(o, d, T_wl, cam.far)
        depth = torch.where(t <= cam.far, t.clamp(min=cam.near), torch.full_like(t, cam.miss_value))
        return depth.view(T_wc.shape[0], 1, cam.height, cam.width)

    # --- checked entry points ----------------------------------------------------------------

    def render(
        self,
        T_wc: torch.Tensor,
        T_wl: torch.Tensor | None = None,
        intrinsics_scale: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Like :meth:`render_unchecked`, after validating every argument (syncs).

        Raises:
            ShapeError: a pose tensor has the wrong shape, or ``T_wl`` is missing / has the wrong
                number of links while the scene has links.
            DeviceError: an argument is not on the scene's device.
            NonFiniteError: a pose or scale holds NaN or inf.
            RangeError: a rotation block is not orthonormal, or a scale is not positive.
        """
        B = self._check_pose("T_wc", T_wc, (None, 4, 4))
        if self.links is not None:
            if T_wl is None:
                raise ShapeError(
                    f"T_wl is required: the scene has {self.links.num_links} links "
                    f"({', '.join(self.links.names)})"
                )
            self._check_pose("T_wl", T_wl, (B, self.links.num_links, 4, 4))
        if intrinsics_scale is not None:
            s = intrinsics_scale
            if not isinstance(s, torch.Tensor) or s.shape not in ((B,), (B, 4)):
                raise ShapeError(
                    f"intrinsics_scale must have shape ({B},) or ({B}, 4), "
                    f"got {getattr(s, 'shape', type(s))}"
                )
            if not bool(torch.isfinite(s).all()):
                raise NonFiniteError("intrinsics_scale holds NaN or inf")
            if not bool((s > 0).all()):
                raise RangeError("intrinsics_scale must be > 0")
        return self.render_unchecked(T_wc, T_wl, intrinsics_scale)

    def render_from_body(
        self,
        T_wb: torch.Tensor,
        T_wl: torch.Tensor | None = None,
        intrinsics_scale: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Checked render from poses of the mount body (``camera.mount.body``).

        Args:
            T_wb: Mount body poses, world frame. Shape: (B, 4, 4).
            T_wl: Link poses. Shape: (B, L, 4, 4).
            intrinsics_scale: Shape: (B,) or (B, 4), or None.

        Returns:
            Z-depth in metres. Shape: (B, 1, H, W).
        """
        self._check_pose("T_wb", T_wb, (None, 4, 4))
        return self.render(camera_poses_w(T_wb, self.camera.mount), T_wl, intrinsics_scale)

    def _check_pose(self, name: str, T: torch.Tensor, shape) -> int:
        check_tensor(name, T, shape)
        dev = self._device()
        if dev is not None and T.device != dev:
            raise DeviceError(f"{name} is on {T.device}, the scene on {dev}")
        if not bool(torch.isfinite(T).all()):
            raise NonFiniteError(f"{name} holds NaN or inf")
        Rm = T[..., :3, :3]
        eye = torch.eye(3, dtype=T.dtype, device=T.device)
        err = (Rm.transpose(-1, -2) @ Rm - eye).abs().amax() if T.numel() else 0.0
        tol = 1e-3 if T.dtype != torch.float64 else 1e-8
        if float(err) > tol:
            raise RangeError(f"{name}: rotation blocks are not orthonormal (max error {err:.2e})")
        bottom = T[..., 3, :] - torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=T.dtype, device=T.device)
        if T.numel() and float(bottom.abs().amax()) > 1e-6:
            raise RangeError(f"{name}: last row of a homogeneous transform must be (0, 0, 0, 1)")
        return int(T.shape[0])

    def _device(self) -> torch.device | None:
        if self.grid is not None:
            return self.grid.heights.device
        if self.links is not None:
            return self.links.W.device
        return None
