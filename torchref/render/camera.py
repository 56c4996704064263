"""Pinhole depth camera: intrinsics, chest mount and world-frame ray generation.

Conventions:

* Image ``(H, W) = (26, 30)`` (rows, columns). Pixel ``(row v, col u)`` has its centre at image
  coordinates ``(u + 0.5, v + 0.5)``: with ``cx = 14.99 ~ W / 2`` and ``cy = 13.0 = H / 2`` the
  principal point sits at the image centre.
* Optical frame ``c`` (OpenCV): x right, y down, z forward along the optical axis.
* Ray directions are *not* normalised: the camera-frame direction of a pixel is
  ``((u + 0.5 - cx) / fx, (v + 0.5 - cy) / fy, 1)``, so the ray parameter ``t`` of a hit equals
  its Z-depth (distance to the image plane), in any frame the ray is moved to by a rigid motion.
* The mount: a fixed offset ``pos_b`` on a robot body plus a pitch about the body's +y axis.
  Pitch 0 looks along body +x; a positive pitch looks down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch

from torchref.exceptions import ConfigError, ShapeError
from torchref.robots import g1

# Default mount: the canonical G1 camera of ``torchref.robots.g1`` (torso_link, 65 deg down).
# The public anchor's (0.153, 0, 0.107) m from a 21-DoF waist_yaw_link lands at (0.157, 0, 0.063)
# in this model's torso_link, 8.6 cm in front of the chest; g1.py keeps the height and pulls the
# camera back to just outside the torso mesh, so rays never start inside the robot.
DEFAULT_MOUNT_BODY = g1.CAMERA_PARENT_BODY
DEFAULT_MOUNT_POS_B = tuple(float(v) for v in g1.CAMERA_POS_TORSO)
DEFAULT_MOUNT_PITCH_DEG = math.degrees(g1.CAMERA_PITCH_DOWN_RAD)


@dataclass(frozen=True)
class CameraMount:
    """Where the camera sits on the robot.

    Attributes:
        body: Name of the robot body the camera is rigidly attached to.
        pos_b: Camera optical centre in the body frame, metres. Shape: (3,).
        pitch_deg: Rotation about the body's +y axis in degrees; positive looks down.
    """

    body: str = DEFAULT_MOUNT_BODY
    pos_b: tuple[float, float, float] = DEFAULT_MOUNT_POS_B
    pitch_deg: float = DEFAULT_MOUNT_PITCH_DEG


@dataclass(frozen=True)
class PinholeCameraConfig:
    """Pinhole depth camera (defaults: the paper's 26x30 image, ZED Mini intrinsics).

    Attributes:
        height: Image rows H.
        width: Image columns W.
        fx: Focal length along image x (columns), pixels.
        fy: Focal length along image y (rows), pixels.
        cx: Principal point x, pixels (pixel centres at u + 0.5).
        cy: Principal point y, pixels (pixel centres at v + 0.5).
        near: Z-depths below this (metres) are clipped up to it.
        far: Largest Z-depth in metres: hits beyond it count as no hit.
        no_hit_value: Z-depth reported for pixels without a hit within ``far`` (default ``far``).
        mount: Where the camera sits on the robot.
    """

    height: int = g1.CAMERA_IMAGE_HW[0]
    width: int = g1.CAMERA_IMAGE_HW[1]
    fx: float = g1.CAMERA_INTRINSICS[0]
    fy: float = g1.CAMERA_INTRINSICS[1]
    cx: float = g1.CAMERA_INTRINSICS[2]
    cy: float = g1.CAMERA_INTRINSICS[3]
    near: float = 0.0
    far: float = 10.0
    no_hit_value: float | None = None
    mount: CameraMount = field(default_factory=CameraMount)

    def __post_init__(self) -> None:
        if self.height < 1 or self.width < 1:
            raise ConfigError(f"height and width must be >= 1, got {self.height}x{self.width}")
        if not (self.fx > 0 and self.fy > 0 and math.isfinite(self.fx * self.fy)):
            raise ConfigError(f"fx and fy must be finite and > 0, got fx={self.fx}, fy={self.fy}")
        if not (math.isfinite(self.cx) and math.isfinite(self.cy)):
            raise ConfigError(f"cx and cy must be finite, got cx={self.cx}, cy={self.cy}")
        if not (0.0 <= self.near < self.far) or not math.isfinite(self.far):
            raise ConfigError(f"need 0 <= near < far < inf, got near={self.near}, far={self.far}")
        if self.no_hit_value is not None and not math.isfinite(self.no_hit_value):
            raise ConfigError(f"no_hit_value must be finite, got {self.no_hit_value}")

    @property
    def num_rays(self) -> int:
        """Rays per image, H * W."""
        return self.height * self.width

    @property
    def miss_value(self) -> float:
        """The Z-depth written for pixels without a hit."""
        return self.far if self.no_hit_value is None else float(self.no_hit_value)


def intrinsics_matrix(
    cfg: PinholeCameraConfig,
    intrinsics_scale: torch.Tensor | None = None,
    *,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """The camera matrix K, optionally scaled per env.

    Args:
        cfg: Camera configuration.
        intrinsics_scale: Per-env factors for ``(fx, fy, cx, cy)``; ``(B,)`` scales the focal
            lengths only. Shape: (B,) or (B, 4). ``None`` gives one unscaled matrix (B = 1).

    Returns:
        K. Shape: (B, 3, 3).
    """
    f = _intrinsics_vector(cfg, intrinsics_scale, dtype, device)
    K = torch.zeros(f.shape[0], 3, 3, dtype=f.dtype, device=f.device)
    K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2] = f[:, 0], f[:, 1], f[:, 2], f[:, 3]
    K[:, 2, 2] = 1.0
    return K


def _intrinsics_vector(cfg, scale, dtype, device) -> torch.Tensor:
    if scale is not None:
        dtype, device = scale.dtype, scale.device
    base = torch.tensor([cfg.fx, cfg.fy, cfg.cx, cfg.cy], dtype=dtype, device=device)
    if scale is None:
        return base[None]
    if scale.dim() == 1:
        return base[None] * torch.stack(
            [scale, scale, torch.ones_like(scale), torch.ones_like(scale)], dim=-1
        )
    if scale.dim() == 2 and scale.shape[1] == 4:
        return base[None] * scale
    raise ShapeError(f"intrinsics_scale must have shape (B,) or (B, 4), got {tuple(scale.shape)}")


def pixel_directions_c(
    cfg: PinholeCameraConfig,
    intrinsics_scale: torch.Tensor | None = None,
    *,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Unnormalised ray directions in the optical frame, z component 1 (so t = Z-depth).

    Pixels are in row-major order: index ``v * W + u``.

    Args:
        cfg: Camera configuration.
        intrinsics_scale: Per-env intrinsics factors, see :func:`intrinsics_matrix`.
            Shape: (B,) or (B, 4), or None.

    Returns:
        Directions, camera frame. Shape: (B, H * W, 3) (B = 1 without a scale).
    """
    f = _intrinsics_vector(cfg, intrinsics_scale, dtype, device)
    v, u = torch.meshgrid(
        torch.arange(cfg.height, dtype=f.dtype, device=f.device) + 0.5,
        torch.arange(cfg.width, dtype=f.dtype, device=f.device) + 0.5,
        indexing="ij",
    )
    u, v = u.reshape(1, -1), v.reshape(1, -1)
    x = (u - f[:, 2:3]) / f[:, 0:1]
    y = (v - f[:, 3:4]) / f[:, 1:2]
    return torch.stack([x, y, torch.ones_like(x)], dim=-1)


def mount_transform(
    mount: CameraMount, *, dtype: torch.dtype = torch.float32, device=None
) -> torch.Tensor:
    """Homogeneous transform from the optical frame to the mount body frame, ``T_bc``.

    The optical axis z_c is body +x pitched down by ``pitch_deg``; x_c points to body -y (right),
    y_c completes the right-handed frame (down in the image).

    Returns:
        T_bc. Shape: (4, 4).
    """
    p = math.radians(mount.pitch_deg)
    cp, sp = math.cos(p), math.sin(p)
    # Columns: x_c, y_c, z_c expressed in the body frame. R_y(p) applied to the level optical
    # frame (x_c = -y_b, y_c = -z_b, z_c = +x_b).
    R = torch.tensor(
        [[0.0, -sp, cp], [-1.0, 0.0, 0.0], [0.0, -cp, -sp]], dtype=torch.float64, device=device
    )
    T = torch.eye(4, dtype=torch.float64, device=device)
    T[:3, :3] = R
    T[:3, 3] = torch.tensor(mount.pos_b, dtype=torch.float64, device=device)
    return T.to(dtype)


def camera_poses_w(T_wb: torch.Tensor, mount: CameraMount) -> torch.Tensor:
    """World poses of the camera from world poses of its mount body.

    Args:
        T_wb: Mount body poses, world frame. Shape: (B, 4, 4).
        mount: Camera mount.

    Returns:
        T_wc. Shape: (B, 4, 4).
    """
    return T_wb @ mount_transform(mount, dtype=T_wb.dtype, device=T_wb.device)


def camera_rays_w(T_wc: torch.Tensor, dirs_c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """World-frame ray origins and (unnormalised) directions for camera poses.

    Args:
        T_wc: Camera poses, world frame. Shape: (B, 4, 4).
        dirs_c: Optical-frame directions from :func:`pixel_directions_c`.
            Shape: (B, N, 3) or (1, N, 3).

    Returns:
        origins_w (B, N, 3) and dirs_w (B, N, 3).
    """
    R = T_wc[:, :3, :3]
    dirs_w = dirs_c @ R.transpose(1, 2)
    origins_w = T_wc[:, None, :3, 3].expand(-1, dirs_w.shape[1], -1)
    return origins_w, dirs_w
