"""Parity with MuJoCo: our depth camera vs ``mujoco.mj_multiRay`` on the compiled G1 + terrain."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch

from torchref.render import (
    G1_SELF_SCAN_LINKS,
    DepthScene,
    PinholeCameraConfig,
    build_link_meshes,
    camera_poses_w,
    camera_rays_w,
    g1_link_geometry,
    load_g1_link_meshes,
    pixel_directions_c,
)
from torchref.render.mesh_raycast import _link_mesh_geom
from torchref.robots.g1 import mjcf_path
from torchref.terrain.generator import TerrainConfig, TerrainType, generate
from torchref.terrain.heightfield import HeightField
from torchref.terrain.mujoco_terrain import add_heightfield

CAM = PinholeCameraConfig()


@pytest.fixture(scope="module")
def world():
    """G1 on a generated stairs + stepping-stones terrain, 3 poses; MuJoCo reference depths."""
    grid = generate(
        TerrainConfig(
            columns=(TerrainType.STAIRS_UP, TerrainType.STONES),
            num_levels=2,
            size_m=6.0,
            border_m=0.5,
        )
    )
    hf = grid.heightfield
    spec = mujoco.MjSpec.from_file(str(mjcf_path("g1.xml")))
    add_heightfield(spec, hf)
    m = spec.compile()
    d = mujoco.MjData(m)
    tid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "terrain")
    # MuJoCo stores normalised float32 elevations: cast against exactly what it compiled.
    n_r, n_c = hf.heights.shape
    heights = m.hfield_data.reshape(n_r, n_c).astype(np.float64)
    heights = heights * m.hfield_size[m.geom_dataid[tid]][2] + m.geom_pos[tid][2]
    bodies = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in G1_SELF_SCAN_LINKS]
    geoms = [_link_mesh_geom(m, b) for b in bodies]
    m.geom_group[:] = 0
    m.geom_group[geoms + [tid]] = 5  # cast only against the terrain and the 8 link meshes
    group = np.array([0, 0, 0, 0, 0, 1], np.uint8)
    rng = np.random.default_rng(0)
    # On the stairs' platform, on a stair flight, on the stepping stones (torso ~1 m up).
    spots = [(3.0, 9.0, 0.92), (1.6, 3.0, 0.0), (9.0, 9.3, 0.0)]
    T_wb, T_wl, ref = [], [], []
    for x, y, z in spots:
        q = m.qpos0.copy()
        q[0:3] = (x, y, z + 0.8)
        yaw = rng.uniform(-np.pi, np.pi)
        q[3:7] = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
        q[7:] += rng.uniform(-0.5, 0.5, m.nq - 7)
        q[7 + 3] = rng.uniform(0.3, 1.2)  # bend a knee into view
        d.qpos[:] = q
        mujoco.mj_forward(m, d)

        def pose(b):
            T = np.eye(4)
            T[:3, :3] = d.xmat[b].reshape(3, 3)
            T[:3, 3] = d.xpos[b]
            return T

        T_wb.append(pose(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "torso_link")))
        T_wl.append(np.stack([pose(b) for b in bodies]))
        Twc = camera_poses_w(torch.from_numpy(T_wb[-1])[None], CAM.mount)
        o, dr = camera_rays_w(Twc, pixel_directions_c(CAM, dtype=torch.float64))
        dn = dr[0].numpy()
        L = np.linalg.norm(dn, axis=1)
        dist = np.zeros(CAM.num_rays)
        gid = np.zeros(CAM.num_rays, np.int32)
        mujoco.mj_multiRay(
            m, d, o[0, 0].numpy(), (dn / L[:, None]).ravel(), group, 1, -1, gid, dist, None,
            CAM.num_rays, 100.0,
        )  # fmt: skip
        z = np.where(dist >= 0, dist / L, np.inf)
        ref.append((np.where(z <= CAM.far, z, CAM.far), np.isin(gid, geoms)))
    hf_mj = HeightField.from_tensor(torch.from_numpy(heights), hf.origin_xy_w.double(), hf.spacing)
    return {
        "hf": hf_mj,
        "T_wb": torch.from_numpy(np.stack(T_wb)),
        "T_wl": torch.from_numpy(np.stack(T_wl)),
        "depth": torch.from_numpy(np.stack([r[0] for r in ref])),
        "link_hit": torch.from_numpy(np.stack([r[1] for r in ref])),
    }


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_depth_matches_mujoco_on_terrain_and_links(world, device, dtype):
    links = build_link_meshes(G1_SELF_SCAN_LINKS, g1_link_geometry(), dtype=dtype, device=device)
    scene = DepthScene(CAM, world["hf"].to(device, dtype), links)
    Twc = camera_poses_w(world["T_wb"], CAM.mount).to(device, dtype)
    depth = scene.render(Twc, world["T_wl"].to(device, dtype)).view(3, -1).double().cpu()
    ref = world["depth"]
    assert int(world["link_hit"].sum()) >= 20  # the legs are in view
    assert float(((ref < CAM.far) == (depth < CAM.far)).double().mean()) >= 0.999
    both = (ref < CAM.far) & (depth < CAM.far)
    assert int(both.sum()) > 2000
    assert float((depth - ref)[both].abs().max()) <= 1e-3


def test_simplified_links_error_is_bounded(world):
    # The 256-face links change the depth only where the legs are seen. Measured here: ~2 mm
    # median error on leg pixels; ~7 % of leg pixels flip at the silhouette (the simplified leg
    # is slightly thinner or fatter), which a 26x30 image cannot resolve anyway.
    scene = DepthScene(CAM, world["hf"], load_g1_link_meshes(max_faces=256, dtype=torch.float64))
    Twc = camera_poses_w(world["T_wb"], CAM.mount)
    depth = scene.render(Twc, world["T_wl"]).view(3, -1)
    legs = world["link_hit"]
    err = (depth - world["depth"]).abs()
    assert float((err[~legs] > 1e-3).double().mean()) < 0.01
    assert float(err[legs].median()) <= 5e-3
    assert float((err[legs] > 5e-2).double().mean()) < 0.15
