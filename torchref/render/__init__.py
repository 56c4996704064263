"""Torch-native depth camera: pinhole rays, heightfield and self-scan ray casting, noise."""

from torchref.render.camera import (
    CameraMount,
    PinholeCameraConfig,
    camera_poses_w,
    camera_rays_w,
    intrinsics_matrix,
    mount_transform,
    pixel_directions_c,
)
from torchref.render.downsample import nanmean_downsample
from torchref.render.heightfield_raycast import (
    HeightfieldGrid,
    build_heightfield_grid,
    raycast_heightfield,
)
from torchref.render.mesh_raycast import (
    G1_SELF_SCAN_LINKS,
    LinkMeshes,
    build_link_meshes,
    g1_link_geometry,
    load_g1_link_meshes,
    raycast_links,
    simplify_mesh,
)
from torchref.render.noise import (
    DepthNoiseConfig,
    DepthPostprocessConfig,
    apply_depth_noise,
    bias_plane_image,
    no_noise,
    postprocess_depth,
    sample_bias_planes,
)
from torchref.render.scene import DepthScene, RaycastConfig

__all__ = [
    "G1_SELF_SCAN_LINKS",
    "CameraMount",
    "DepthNoiseConfig",
    "DepthPostprocessConfig",
    "DepthScene",
    "HeightfieldGrid",
    "LinkMeshes",
    "PinholeCameraConfig",
    "RaycastConfig",
    "apply_depth_noise",
    "bias_plane_image",
    "build_heightfield_grid",
    "build_link_meshes",
    "camera_poses_w",
    "camera_rays_w",
    "g1_link_geometry",
    "intrinsics_matrix",
    "load_g1_link_meshes",
    "mount_transform",
    "nanmean_downsample",
    "no_noise",
    "pixel_directions_c",
    "postprocess_depth",
    "raycast_heightfield",
    "raycast_links",
    "sample_bias_planes",
    "simplify_mesh",
]
