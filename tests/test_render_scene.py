"""DepthScene entry points: camera model, checked-input errors, NaN safety, occlusion."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh

from torchref.exceptions import ConfigError, NonFiniteError, RangeError, ShapeError
from torchref.render import (
    CameraMount,
    DepthScene,
    PinholeCameraConfig,
    build_link_meshes,
    intrinsics_matrix,
    mount_transform,
    pixel_directions_c,
)
from torchref.terrain.heightfield import HeightField

CAM = PinholeCameraConfig()
DOWN = torch.tensor(
    [[1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, -1.0, 1.2], [0, 0, 0, 1.0]], dtype=torch.float64
)


def _flat(device, z=0.0):
    return HeightField.from_tensor(
        torch.full((41, 41), z, dtype=torch.float64, device=device), (-1.0, -1.0), 0.05
    )


def _box_links(device):
    box = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    return build_link_meshes(
        ("box",), [(box.vertices, box.faces)], dtype=torch.float64, device=device
    )


def test_intrinsics_defaults_and_scaling():
    K = intrinsics_matrix(CAM, dtype=torch.float64)[0]
    torch.testing.assert_close(
        K, torch.tensor([[25.99, 0, 14.99], [0, 27.87, 13.0], [0, 0, 1]], dtype=torch.float64)
    )
    s = torch.tensor([0.98, 1.02], dtype=torch.float64)
    Ks = intrinsics_matrix(CAM, s)
    torch.testing.assert_close(Ks[:, 0, 0], 25.99 * s)
    torch.testing.assert_close(Ks[:, 1, 2], torch.full_like(s, 13.0))
    d = pixel_directions_c(CAM, s)
    # Pixel (v=0, u=0): ((0.5 - 14.99) / (25.99 s), (0.5 - 13) / (27.87 s), 1).
    torch.testing.assert_close(d[:, 0, 0], (0.5 - 14.99) / (25.99 * s))
    torch.testing.assert_close(d[:, 0, 1], (0.5 - 13.0) / (27.87 * s))


def test_mount_looks_65_deg_down():
    T = mount_transform(CameraMount(), dtype=torch.float64)
    R = T[:3, :3]
    torch.testing.assert_close(R.T @ R, torch.eye(3, dtype=torch.float64))
    assert float(torch.det(R)) == pytest.approx(1.0)
    z_c = R[:, 2]  # optical axis in the torso frame: (cos 65, 0, -sin 65)
    c, s = math.cos(math.radians(65)), math.sin(math.radians(65))
    torch.testing.assert_close(z_c, torch.tensor([c, 0.0, -s], dtype=torch.float64))
    torch.testing.assert_close(R[:, 0], torch.tensor([0.0, -1.0, 0.0], dtype=torch.float64))


def test_mount_matches_kinematics_camera_frame():
    from torchref.kinematics import G1Kinematics

    kin = G1Kinematics(dtype=torch.float64)
    q = torch.zeros(1, 36, dtype=torch.float64)
    q[:, 3] = 1.0
    frames = kin.frame_poses(q, ["torso_link", "camera_optical"])
    T_expect = frames["torso_link"] @ mount_transform(CameraMount(), dtype=torch.float64)
    torch.testing.assert_close(frames["camera_optical"], T_expect, atol=1e-9, rtol=0)


def test_range_clipping_and_miss_value(device):
    cam = PinholeCameraConfig(near=1.25, far=3.0, no_hit_value=-1.0)
    scene = DepthScene(cam, _flat(device))
    T = torch.stack([DOWN, DOWN.clone()]).to(device)
    T[1, 2, 3] = 5.0  # floor 5 m away, beyond far
    depth = scene.render(T)
    assert bool((depth[0] == 1.25).all())  # 1.2 m is clipped up to near
    assert bool((depth[1] == -1.0).all())


def test_links_occlude_terrain_and_terrain_occludes_links(device):
    links = _box_links(device)
    scene = DepthScene(CAM, _flat(device), links)
    T_wl = torch.eye(4, dtype=torch.float64, device=device).repeat(2, 1, 1, 1)
    T_wl[0, 0, 2, 3] = 0.6  # box between camera and floor: top face at 0.65 -> depth 0.55
    T_wl[1, 0, 2, 3] = -0.5  # box buried under the floor: invisible
    depth = scene.render(DOWN.to(device).repeat(2, 1, 1), T_wl)
    centre = depth[:, 0, 13, 15]
    torch.testing.assert_close(
        centre, torch.tensor([0.55, 1.2], dtype=torch.float64, device=device)
    )
    assert bool((depth[1] == 1.2).all())


def test_checked_entry_point_rejects_bad_input(device):
    scene = DepthScene(CAM, _flat(device), _box_links(device))
    T = DOWN.to(device)[None]
    T_wl = torch.eye(4, dtype=torch.float64, device=device)[None, None]
    bad = T.clone()
    bad[0, 0, 3] = float("nan")
    with pytest.raises(NonFiniteError, match="T_wc"):
        scene.render(bad, T_wl)
    bad_l = T_wl.clone()
    bad_l[0, 0, 1, 1] = float("inf")
    with pytest.raises(NonFiniteError, match="T_wl"):
        scene.render(T, bad_l)
    with pytest.raises(ShapeError, match="T_wl"):
        scene.render(T)
    with pytest.raises(ShapeError, match="T_wc"):
        scene.render(T[0], T_wl)
    with pytest.raises(ShapeError, match="T_wl"):
        scene.render(T, T_wl.repeat(1, 2, 1, 1))
    skew = T.clone()
    skew[0, 0, 0] = 2.0
    with pytest.raises(RangeError, match="T_wc"):
        scene.render(skew, T_wl)
    with pytest.raises(RangeError, match="intrinsics_scale"):
        scene.render(T, T_wl, torch.tensor([-1.0], dtype=torch.float64, device=device))
    with pytest.raises(ConfigError):
        PinholeCameraConfig(near=5.0, far=1.0)
    with pytest.raises(ConfigError):
        DepthScene(CAM, terrain=np.zeros((3, 3)))


def test_unchecked_nan_poses_give_miss_value_not_nan(device):
    scene = DepthScene(CAM, _flat(device), _box_links(device))
    T = DOWN.to(device).repeat(3, 1, 1)
    T[0, 0, 3] = float("nan")
    T[1, :3, :3] = float("nan")
    T_wl = torch.eye(4, dtype=torch.float64, device=device).repeat(3, 1, 1, 1)
    T_wl[2, 0, :3, 3] = float("nan")
    depth = scene.render_unchecked(T, T_wl)
    assert bool(torch.isfinite(depth).all())
    assert bool((depth[:2] == CAM.miss_value).all())
    assert bool((depth[2] == 1.2).all())  # NaN link pose: the link is ignored, terrain seen
