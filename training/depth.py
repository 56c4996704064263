"""The env's depth camera: :class:`torchref.render.DepthScene` on the terrain and the robot's
self-occlusion links, posed from the simulated torso and link frames, with the paper's noise.

Per step it returns the noise-free image for the critic and the noised one for the actor, both
post-processed for the network (``(d - 0.75) * 0.5``, clipped, invalid pixels at 0). Per
episode each env draws a bias plane and an intrinsics scale (domain randomisation); per
rendered frame the uniform pixel noise is new.
"""

from __future__ import annotations

import torch

from torchref.exceptions import ConfigError
from torchref.render import (
    DepthNoiseConfig,
    DepthPostprocessConfig,
    DepthScene,
    PinholeCameraConfig,
    apply_depth_noise,
    camera_poses_w,
    load_g1_link_meshes,
    postprocess_depth,
    sample_bias_planes,
)
from torchref.render.mesh_raycast import G1_SELF_SCAN_LINKS
from torchref.render.scene import RaycastConfig
from torchref.rotations import quat_to_matrix
from torchref.terrain.heightfield import HeightField
from training.randomization import scale_range

# A flat "terrain" for the plane scene: two samples per side cover any reachable area.
_FLAT_HALF_M = 500.0


def pose_matrices(pos_w: torch.Tensor, quat_wxyz: torch.Tensor) -> torch.Tensor:
    """Homogeneous transforms from positions and wxyz quaternions. Shapes: (..., 3), (..., 4)
    -> (..., 4, 4)."""
    T = torch.zeros(*pos_w.shape[:-1], 4, 4, dtype=pos_w.dtype, device=pos_w.device)
    T[..., :3, :3] = quat_to_matrix(quat_wxyz)
    T[..., :3, 3] = pos_w
    T[..., 3, 3] = 1.0
    return T


class DepthCamera:
    """Chest depth camera of B envs.

    Args:
        num_envs: B.
        heightfield: The terrain (None: the flat plane z = 0).
        link_names: Self-occlusion bodies, in the order their poses are passed.
        device: Torch device.
        intrinsics_range: Per-episode focal/principal-point scale range.
        noise: Depth noise ranges.
        gen: Random generator on ``device``.
        compiled: Heightfield ray-march iteration through ``torch.compile`` (~25 % faster per
            frame at 64 envs on the CPU; a one-off compile).
    """

    def __init__(
        self,
        num_envs: int,
        heightfield: HeightField | None,
        link_names: tuple[str, ...],
        device: torch.device,
        intrinsics_range: tuple[float, float],
        noise: DepthNoiseConfig | None = None,
        gen: torch.Generator | None = None,
        compiled: bool = False,
    ) -> None:
        if heightfield is None:
            h = torch.zeros(2, 2, device=device)
            heightfield = HeightField.from_tensor(
                h, (-_FLAT_HALF_M, -_FLAT_HALF_M), 2 * _FLAT_HALF_M
            )
        if tuple(link_names) != tuple(G1_SELF_SCAN_LINKS):
            raise ConfigError(f"link poses must come in {G1_SELF_SCAN_LINKS} order")
        self.camera = PinholeCameraConfig()
        self.scene = DepthScene(
            camera=self.camera,
            terrain=heightfield.to(device, torch.float32),
            links=load_g1_link_meshes(tuple(link_names), device=device),
            raycast=RaycastConfig(compiled=compiled),
        )
        self.noise = noise or DepthNoiseConfig()
        self.post = DepthPostprocessConfig()
        self.gen = gen
        self.intrinsics_range = intrinsics_range
        self.device = device
        self.bias = torch.zeros(num_envs, 3, device=device)
        self.intrinsics = torch.ones(num_envs, device=device)
        self.reset(torch.arange(num_envs, device=device))

    def reset(self, env_ids: torch.Tensor) -> None:
        """New per-episode bias planes and intrinsics scales for ``env_ids``."""
        k = env_ids.numel()
        self.bias[env_ids] = sample_bias_planes(
            self.noise, k, generator=self.gen, device=self.device
        )
        self.intrinsics[env_ids] = scale_range(k, self.intrinsics_range, self.gen, self.device)

    def render(
        self,
        torso_pos_w: torch.Tensor,
        torso_quat_w: torch.Tensor,
        link_pos_w: torch.Tensor,
        link_quat_w: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(noisy, clean)`` post-processed depth images. Each Shape: (B, 1, 26, 30).

        Args:
            torso_pos_w: Camera mount body position. Shape: (B, 3).
            torso_quat_w: Its orientation, wxyz. Shape: (B, 4).
            link_pos_w: Self-occlusion link positions. Shape: (B, L, 3).
            link_quat_w: Their orientations, wxyz. Shape: (B, L, 4).
        """
        T_wc = camera_poses_w(pose_matrices(torso_pos_w, torso_quat_w), self.camera.mount)
        T_wl = pose_matrices(link_pos_w, link_quat_w)
        depth = self.scene.render_unchecked(T_wc, T_wl, self.intrinsics)
        noisy = apply_depth_noise(
            depth, self.noise, self.camera.miss_value, generator=self.gen, coeffs=self.bias
        )
        return postprocess_depth(noisy, self.post), postprocess_depth(depth, self.post)
