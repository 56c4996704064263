"""Depth camera benchmark: rays/s of our torch ray casters vs MuJoCo and trimesh, one scene.

Scene (docs/depth_camera.md, "Benchmark"): 16 m x 16 m at 5 cm (321 x 321 samples, 204,800
triangles): stairs (0.15 m rise, 0.3 m tread), a 0.3 slope and a rough patch; cameras at random
spots and yaws, 1.1 m above the ground, pitched 65 deg down, 26 x 30 = 780 rays each. Baselines cast
the *same* triangles: ``mujoco.mj_multiRay`` on the terrain as a mesh geom and as an hfield geom,
and trimesh's ``ray_triangle`` intersector. Prints one JSON object per line.
"""

from __future__ import annotations

import os

# Passive OpenMP waits: with busy-waiting threads a loaded 2-core machine slows eager torch 10x.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
import math
import resource
import sys
import time

import mujoco
import numpy as np
import torch
import trimesh
from common import emit as _emit_json  # noqa: E402
from common import median_seconds  # noqa: E402

from torchref.render import (
    G1_SELF_SCAN_LINKS,
    DepthScene,
    PinholeCameraConfig,
    camera_rays_w,
    load_g1_link_meshes,
    mount_transform,
    pixel_directions_c,
    raycast_heightfield,
)
from torchref.render.mesh_raycast import g1_link_geometry
from torchref.terrain.heightfield import HeightField
from torchref.terrain.mujoco_terrain import add_heightfield

CAM = PinholeCameraConfig()
DEVICE = "cpu"
RENDER_DEVICE = "2-core x86-64 CPU, torch 2.13 CPU (2 threads); MuJoCo 1 thread"


def emit(name, value, unit, baseline=None, baseline_value=None, speedup=None):
    _emit_json(name, value, unit, baseline, baseline_value, speedup, RENDER_DEVICE)


def scene_heights() -> HeightField:
    n, s = 321, 0.05
    x = s * torch.arange(n, dtype=torch.float64)
    Y, X = torch.meshgrid(x, x, indexing="ij")
    H = torch.zeros(n, n, dtype=torch.float64)
    stairs = X < 8.0
    H[stairs] = (torch.floor(X / 0.3) * 0.15).clamp(max=1.5)[stairs]
    slope = (X >= 8.0) & (Y < 8.0)
    H[slope] = (0.3 * (X - 8.0))[slope]
    rough = (X >= 8.0) & (Y >= 8.0)
    g = torch.Generator().manual_seed(0)
    H[rough] = (torch.rand(n, n, generator=g, dtype=torch.float64) * 0.1)[rough]
    return HeightField.from_tensor(H, (0.0, 0.0), s)


def camera_poses(hf: HeightField, B: int, seed: int = 1) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    xy = torch.rand(B, 2, generator=g, dtype=torch.float64) * 14.0 + 1.0
    yaw = torch.rand(B, generator=g, dtype=torch.float64) * 2 * math.pi
    T = torch.eye(4, dtype=torch.float64).repeat(B, 1, 1)
    T[:, 0, 0], T[:, 0, 1] = yaw.cos(), -yaw.sin()
    T[:, 1, 0], T[:, 1, 1] = yaw.sin(), yaw.cos()
    T[:, :2, 3] = xy
    T[:, 2, 3] = hf.height_at(xy) + 1.1
    return T @ mount_transform(CAM.mount, dtype=torch.float64)


def median_time(fn, repeats=5, warmup=1):
    return median_seconds(fn, repeats, warmup)


def mj_models(hf: HeightField):
    """The terrain as an hfield geom and as a mesh geom of the same triangles."""
    spec = mujoco.MjSpec()
    add_heightfield(spec, hf)
    m_hf = spec.compile()
    h = hf.heights.numpy()
    n_r, n_c = h.shape
    s = hf.spacing
    c, r = np.meshgrid(np.arange(n_c), np.arange(n_r))
    verts = np.stack([c * s, r * s, h], -1).reshape(-1, 3)
    i00 = (r[:-1, :-1] * n_c + c[:-1, :-1]).ravel()
    faces = np.concatenate(
        [np.stack([i00, i00 + 1, i00 + n_c + 1], 1), np.stack([i00, i00 + n_c + 1, i00 + n_c], 1)]
    )
    spec = mujoco.MjSpec()
    mesh = spec.add_mesh()
    mesh.name = "terrain"
    mesh.uservert = verts.ravel().tolist()
    mesh.userface = faces.ravel().tolist()
    geom = spec.worldbody.add_geom()
    geom.type = mujoco.mjtGeom.mjGEOM_MESH
    geom.meshname = "terrain"
    geom.contype = geom.conaffinity = 0
    m_mesh = spec.compile()
    return m_hf, m_mesh, verts, faces


def mj_cast(model, origins, dirs) -> np.ndarray:
    """Z-depths by mj_multiRay, one call per camera (rays need unit directions)."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    B, N = dirs.shape[:2]
    out = np.empty((B, N))
    dist = np.zeros(N)
    gid = np.zeros(N, np.int32)
    for b in range(B):
        L = np.linalg.norm(dirs[b], axis=1)
        mujoco.mj_multiRay(
            model, data, origins[b, 0], (dirs[b] / L[:, None]).ravel(), None, 1, -1, gid, dist,
            None, N, 100.0,
        )  # fmt: skip
        out[b] = np.where(dist >= 0, dist / L, np.inf)
    return out


def main() -> None:
    torch.set_num_threads(2)
    hf64 = scene_heights()
    hf = hf64.to(dtype=torch.float32)
    scene = DepthScene(CAM, hf)
    dirs_c = pixel_directions_c(CAM)

    def rays(B):
        o, d = camera_rays_w(camera_poses(hf64, B).float(), dirs_c)
        return o.reshape(-1, 3).contiguous(), d.reshape(-1, 3).contiguous()

    # Ours first (peak RSS is process-wide, so measure before the baselines allocate).
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    ours = {}
    for B in (1, 64, 512):
        o, d = rays(B)
        dt = median_time(lambda o=o, d=d: raycast_heightfield(scene.grid, o, d, CAM.far))
        ours[B] = o.shape[0] / dt
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    o, d = rays(512)
    dt_fixed = median_time(
        lambda: raycast_heightfield(scene.grid, o, d, CAM.far, compact_every=0, max_iters=32),
        repeats=3,
    )

    m_hf, m_mesh, verts, faces = mj_models(hf64)
    mj_mesh = {}
    err_max = 0.0
    mask_agree = 1.0
    for B in (1, 64, 512):
        Twc = camera_poses(hf64, B)
        o64, d64 = camera_rays_w(Twc, pixel_directions_c(CAM, dtype=torch.float64))
        o64, d64 = o64.numpy(), d64.numpy()
        dt = median_time(lambda o64=o64, d64=d64: mj_cast(m_mesh, o64, d64), repeats=3)
        mj_mesh[B] = B * CAM.num_rays / dt
        if B == 512:
            ref = mj_cast(m_mesh, o64, d64)
            ref = np.where(ref <= CAM.far, ref, np.inf)
            t = raycast_heightfield(
                scene.grid, torch.from_numpy(o64).float().reshape(-1, 3),
                torch.from_numpy(d64).float().reshape(-1, 3), CAM.far,
            ).double().numpy().reshape(B, -1)  # fmt: skip
            both = np.isfinite(ref) & np.isfinite(t)
            mask_agree = float((np.isfinite(ref) == np.isfinite(t)).mean())
            err_max = float(np.abs(ref[both] - t[both]).max())
    # MuJoCo's hfield ray test and trimesh are slow: time a few cameras (rays/s is per ray).
    Twc = camera_poses(hf64, 4)
    o4, d4 = camera_rays_w(Twc, pixel_directions_c(CAM, dtype=torch.float64))
    dt = median_time(lambda: mj_cast(m_hf, o4.numpy(), d4.numpy()), repeats=1, warmup=0)
    mj_hfield = 4 * CAM.num_rays / dt
    tm = trimesh.Trimesh(verts, faces, process=False)
    inter = trimesh.ray.ray_triangle.RayMeshIntersector(tm)
    o2, d2 = o4[:1].reshape(-1, 3).numpy(), d4[:1].reshape(-1, 3).numpy()
    t0 = time.perf_counter()
    inter.intersects_first(o2, d2)
    tri_rate = o2.shape[0] / (time.perf_counter() - t0)

    fastest = max(mj_mesh[512], mj_hfield)
    for B in (1, 64, 512):
        emit(
            f"raycast_terrain_B{B}", round(ours[B]), "rays/s", "mj_multiRay_mesh",
            round(mj_mesh[B]), round(ours[B] / mj_mesh[B], 2),
        )  # fmt: skip
    emit(
        "raycast_B512", round(ours[512]), "rays/s", "mj_multiRay_fastest(mesh)",
        round(fastest), round(ours[512] / fastest, 2),
    )  # fmt: skip
    emit(
        "raycast_B512_vs_hfield", round(ours[512]), "rays/s", "mj_multiRay_hfield",
        round(mj_hfield), round(ours[512] / mj_hfield, 1),
    )  # fmt: skip
    emit(
        "raycast_B512_vs_trimesh", round(ours[512]), "rays/s", "trimesh_ray_triangle",
        round(tri_rate), round(ours[512] / tri_rate, 1),
    )  # fmt: skip
    emit(
        "raycast_B512_fixed_iters32", round(o.shape[0] / dt_fixed), "rays/s",
        "raycast_B512_compacting", round(ours[512]), round(o.shape[0] / dt_fixed / ours[512], 2),
    )  # fmt: skip
    if "--compile" in sys.argv:  # opt-in: the one-off compile takes ~25 s on this CPU
        fc = lambda: raycast_heightfield(scene.grid, o, d, CAM.far, compiled=True)  # noqa: E731
        fc()
        dt_c = median_time(fc, repeats=3)
        emit(
            "raycast_B512_compiled", round(o.shape[0] / dt_c), "rays/s",
            "raycast_B512_eager", round(ours[512]), round(o.shape[0] / dt_c / ours[512], 2),
        )  # fmt: skip
    emit("raycast_B512_max_error_vs_mujoco", err_max, "m", None, None, None)
    emit("raycast_B512_hit_mask_agreement", mask_agree, "fraction", None, None, None)
    emit("raycast_peak_rss_increase", round((rss1 - rss0) / 1024, 1), "MiB", None, None, None)

    # Terrain + the 8 simplified G1 leg links, posed by MuJoCo FK (standing, random joints).
    links = load_g1_link_meshes(max_faces=256)
    scene_l = DepthScene(CAM, hf, links)
    B = 512
    Twc, T_wl = g1_poses(hf64, B)
    dt_l = median_time(lambda: scene_l.render_unchecked(Twc, T_wl), repeats=3)
    dt_t = median_time(lambda: scene.render_unchecked(Twc), repeats=3)
    emit(
        "render_terrain_links_B512", round(B * CAM.num_rays / dt_l), "rays/s",
        "render_terrain_only_B512", round(B * CAM.num_rays / dt_t), round(dt_t / dt_l, 2),
    )  # fmt: skip
    emit("render_terrain_links_B512_frame_time", round(dt_l * 1e3, 1), "ms", None, None, None)


def g1_poses(hf: HeightField, B: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Camera and leg-link world poses of B standing G1s (MuJoCo FK), float32."""
    from torchref.robots.g1 import mjcf_path

    m = mujoco.MjModel.from_xml_path(str(mjcf_path("g1.xml")))
    d = mujoco.MjData(m)
    rng = np.random.default_rng(3)
    bodies = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in G1_SELF_SCAN_LINKS]
    torso = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, CAM.mount.body)
    xy = rng.uniform(1.0, 15.0, (B, 2))
    ground = hf.height_at(torch.from_numpy(xy)).numpy()
    T_wb = np.tile(np.eye(4), (B, 1, 1))
    T_wl = np.tile(np.eye(4), (B, len(bodies), 1, 1))
    for b in range(B):
        q = m.qpos0.copy()
        yaw = rng.uniform(-np.pi, np.pi)
        q[0:3] = (xy[b, 0], xy[b, 1], ground[b] + 0.79)
        q[3:7] = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
        q[7:] += rng.uniform(-0.3, 0.3, m.nq - 7)
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        T_wb[b, :3, :3] = d.xmat[torso].reshape(3, 3)
        T_wb[b, :3, 3] = d.xpos[torso]
        T_wl[b, :, :3, :3] = d.xmat[bodies].reshape(-1, 3, 3)
        T_wl[b, :, :3, 3] = d.xpos[bodies]
    Twc = torch.from_numpy(T_wb) @ mount_transform(CAM.mount, dtype=torch.float64)
    return Twc.float(), torch.from_numpy(T_wl).float()


if __name__ == "__main__":
    _ = g1_link_geometry  # the full-resolution links are what the parity tests compare against
    main()
