"""The chest depth camera in a dashboard: its frustum in the scene and its 26x30 image in the panel.

Images for every posed frame of the followed env (env 0) are rendered in one batch when the
rollout changes (:func:`render_depth`); playback only swaps the panel image and moves the frustum.
The renderer is :class:`torchref.render.scene.DepthScene` (exact heightfield ray casting plus
self-scans of the hip, knee and ankle links at their FK poses); where it is not installed the
view says so and draws nothing.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import matplotlib
import numpy as np
import torch
import viser

from viz.dashboard_robot import matrices_to_wxyz_xyz

UPSCALE = 8
"""Panel pixels per depth pixel (nearest neighbour: the 26x30 pixels stay visible)."""

DEPTH_RANGE_M = (0.15, 1.2)
"""Depth mapped onto the colour map's ends; farther and missed rays are drawn black."""


def colorize_depth(depth: np.ndarray, far: float = DEPTH_RANGE_M[1]) -> np.ndarray:
    """Z-depth image to an upscaled RGB image (near = bright, no hit = black).

    Args:
        depth: Z-depth in metres; ``inf``/NaN or beyond ``far`` count as no hit. Shape: (H, W).
        far: Depth drawn at the dark end of the colour map.

    Returns:
        RGB uint8. Shape: (H * UPSCALE, W * UPSCALE, 3).
    """
    d = np.asarray(depth, dtype=np.float64)
    hit = np.isfinite(d) & (d <= far)
    lo = DEPTH_RANGE_M[0]
    s = np.clip((np.where(hit, d, far) - lo) / (far - lo), 0.0, 1.0)
    rgb = matplotlib.colormaps["viridis"](1.0 - s)[..., :3]
    rgb[~hit] = 0.0
    img = (rgb * 255).astype(np.uint8)
    return img.repeat(UPSCALE, axis=0).repeat(UPSCALE, axis=1)


_SCENES: dict[int, tuple[object, object]] = {}


def depth_scene(terrain):
    """The :class:`torchref.render.scene.DepthScene` of a terrain with the G1's self-scanned leg
    links (built once per heightfield: its skip tables take about a second)."""
    from torchref.render.mesh_raycast import load_g1_link_meshes
    from torchref.render.scene import DepthScene

    hf = terrain.heightfield
    # Keyed by identity (heightfields are frozen; tensors do not compare as dictionary keys).
    hit = _SCENES.get(id(hf))
    if hit is None or hit[0] is not hf:
        if len(_SCENES) >= 8:
            _SCENES.clear()
        hit = _SCENES[id(hf)] = (hf, DepthScene(terrain=hf, links=_links(load_g1_link_meshes)))
    return hit[1]


@functools.lru_cache(maxsize=1)
def _links(load):
    return load()


def render_depth(terrain, camera_pose_w: np.ndarray, link_pose_w: np.ndarray) -> np.ndarray:
    """Z-depth images of the terrain and the robot's legs, all cameras in one batch.

    Args:
        terrain: A :class:`viz.dashboard_terrain.DashboardTerrain`.
        camera_pose_w: Optical-frame poses (OpenCV axes). Shape: (N, 4, 4).
        link_pose_w: Poses of the scene's self-scan links, in ``scene.links.names`` order.
            Shape: (N, L, 4, 4).

    Returns:
        Z-depth in metres, ``inf`` where a ray hits nothing within range. Shape: (N, H, W).
    """
    scene = depth_scene(terrain)
    T_wc = torch.as_tensor(camera_pose_w, dtype=torch.float32)
    T_wl = torch.as_tensor(link_pose_w, dtype=torch.float32)
    depth = scene.render_unchecked(T_wc, T_wl)[:, 0]
    miss = depth >= scene.camera.miss_value
    return torch.where(miss, torch.full_like(depth, float("inf")), depth).numpy()


@dataclass(frozen=True)
class DepthFrames:
    """Depth images along a rollout (env 0).

    Attributes:
        poses: Camera optical-frame poses of the posed frames. Shape: (N, 4, 4).
        depth: Z-depth, ``inf`` for no hit. Shape: (N, H, W).
        images: Colourised panel images. Shape: (N, H * UPSCALE, W * UPSCALE, 3).
        stride: Posed frame ``k`` is rollout frame ``k * stride``.
        status: One line for the status panel.
    """

    poses: np.ndarray | None
    depth: np.ndarray | None
    images: np.ndarray | None
    stride: int
    status: str


class DepthView:
    """Depth image panel plus camera frustum.

    Args:
        server: The viser server.
        frustum_path: Scene path of the frustum node.
        folder: GUI folder the image goes into.
    """

    def __init__(self, server: viser.ViserServer, frustum_path: str, folder) -> None:
        self.server = server
        self.status = "waiting for a pose"
        self.frames = DepthFrames(None, None, None, 1, self.status)
        self._shown = -1
        self.panel = self.frustum = None
        try:
            from torchref.render.camera import PinholeCameraConfig
        except ImportError as err:  # the depth renderer is not installed
            self.status = f"renderer unavailable ({err})"
            return
        cfg = PinholeCameraConfig()  # the paper's 26x30 image and ZED Mini intrinsics
        blank = np.zeros((cfg.height * UPSCALE, cfg.width * UPSCALE, 3), np.uint8)
        with folder:
            self.panel = server.gui.add_image(blank, label="Z-depth (bright = near)", format="png")
        fov = 2.0 * math.atan(0.5 * cfg.height / cfg.fy)
        self.frustum = server.scene.add_camera_frustum(
            frustum_path,
            fov=fov,
            aspect=cfg.width / cfg.height,
            scale=0.3,
            thickness=0.012,
            color=(230, 60, 60),
            visible=False,
        )

    @staticmethod
    def compute(terrain, trajectory) -> DepthFrames:
        """Render images for every posed frame of env 0 (no scene access: runs off the GUI)."""
        if trajectory is None:
            return DepthFrames(None, None, None, 1, "needs the posed robot (kinematics)")
        poses = trajectory.camera_pose_w[0]
        try:
            links = depth_scene(terrain).links.names
            depth = render_depth(terrain, poses, trajectory.poses_of(0, links))
        except ImportError as err:
            return DepthFrames(
                poses, None, None, trajectory.stride, f"renderer unavailable ({err})"
            )
        images = np.stack([colorize_depth(d) for d in depth])
        hit = 100.0 * np.isfinite(depth).mean()
        status = f"{depth.shape[0]} images, {hit:.0f} % of rays hit"
        return DepthFrames(poses, depth, images, trajectory.stride, status)

    def set(self, frames: DepthFrames) -> None:
        """Adopt rendered frames (shown from the next :meth:`show`)."""
        if self.frustum is None:
            return
        self.frames = frames
        self.status = frames.status
        self.frustum.visible = frames.poses is not None

    @property
    def depth(self) -> np.ndarray | None:
        """Z-depth images of the posed frames. Shape: (N, H, W)."""
        return self.frames.depth

    def show(self, frame: int) -> None:
        """Show rollout frame ``frame``: move the frustum, swap the image."""
        f = self.frames
        if f.poses is None or self.frustum is None:
            return
        k = min(f.poses.shape[0] - 1, max(0, int(round(frame / f.stride))))
        wxyz, xyz = matrices_to_wxyz_xyz(f.poses[k])
        self.frustum.wxyz = wxyz
        self.frustum.position = xyz
        if f.images is not None and k != self._shown:
            self.panel.image = f.images[k]
            self._shown = k
