"""Demo: simulated 26x30 depth images (terrain + the robot's own legs) next to 3-D camera views."""

from __future__ import annotations

import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from torchref.render import (  # noqa: E402
    G1_SELF_SCAN_LINKS,
    DepthNoiseConfig,
    DepthScene,
    PinholeCameraConfig,
    apply_depth_noise,
    camera_rays_w,
    load_g1_link_meshes,
    mount_transform,
    pixel_directions_c,
)
from torchref.robots import g1  # noqa: E402
from torchref.robots.g1 import mjcf_path  # noqa: E402
from torchref.terrain.generator import TerrainConfig, TerrainType, generate  # noqa: E402


def _poses(hf, spots, seed=0):
    m = mujoco.MjModel.from_xml_path(str(mjcf_path("g1.xml")))
    d = mujoco.MjData(m)
    rng = np.random.default_rng(seed)
    bodies = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in G1_SELF_SCAN_LINKS]
    torso = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "torso_link")
    T_wb, T_wl = [], []
    for x, y, yaw in spots:
        z = float(hf.height_at(torch.tensor([[x, y]], dtype=hf.dtype)))
        q = m.qpos0.copy()
        q[0:3] = (x, y, z + 0.79)
        q[3:7] = (np.cos(yaw / 2), 0, 0, np.sin(yaw / 2))
        hinges = q[g1.HINGE_QPOS_START :]
        hinges += rng.uniform(-0.25, 0.25, hinges.shape[0])
        knee, hip_pitch = g1.joint_indices(("left_knee_joint", "left_hip_pitch_joint"))
        hinges[knee] = 0.9  # left knee bent: the shin swings into view
        hinges[hip_pitch] = -0.6
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)

        def T(b):
            M = np.eye(4)
            M[:3, :3] = d.xmat[b].reshape(3, 3)
            M[:3, 3] = d.xpos[b]
            return M

        T_wb.append(T(torso))
        T_wl.append(np.stack([T(b) for b in bodies]))
    return torch.tensor(np.stack(T_wb)), torch.tensor(np.stack(T_wl))


def render(out_dir: pathlib.Path) -> list[pathlib.Path]:
    """Writes ``depth_camera.png``: three envs, depth image (clean, noisy) and 3-D view."""
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    grid = generate(
        TerrainConfig(
            columns=(TerrainType.STAIRS_UP, TerrainType.STONES, TerrainType.ROUGH),
            num_levels=2,
            size_m=6.0,
            border_m=0.5,
        )
    )
    hf = grid.heightfield.to(dtype=torch.float64)
    cam = PinholeCameraConfig()
    scene = DepthScene(cam, hf, load_g1_link_meshes(max_faces=256, dtype=torch.float64))
    spots = [(1.3, 9.0, 0.0), (9.0, 9.0, 0.6), (15.0, 3.0, -0.4)]
    titles = ["stairs up", "stepping stones", "rough"]
    T_wb, T_wl = _poses(hf, spots)
    Twc = T_wb @ mount_transform(cam.mount, dtype=torch.float64)
    depth = scene.render(Twc, T_wl)
    g = torch.Generator().manual_seed(0)
    noisy = apply_depth_noise(
        depth, DepthNoiseConfig(dropout_prob=0.02), cam.miss_value, generator=g
    )
    terrain_only = DepthScene(cam, hf).render(Twc)
    legs = (depth < terrain_only - 1e-4)[:, 0]
    o, d = camera_rays_w(Twc, pixel_directions_c(cam, dtype=torch.float64))
    hits = (o + depth.view(3, -1, 1) * d).numpy()

    fig = plt.figure(figsize=(13, 10))
    for i in range(3):
        ax = fig.add_subplot(3, 3, 1 + i)
        im = ax.imshow(depth[i, 0].numpy(), cmap="viridis", vmin=0.3, vmax=2.5)
        ax.contour(legs[i].numpy(), levels=[0.5], colors="r", linewidths=0.8)
        ax.set_title(f"{titles[i]}: Z-depth (legs outlined)", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
        fig.colorbar(im, ax=ax, fraction=0.04, label="m")
        ax = fig.add_subplot(3, 3, 4 + i)
        ax.imshow(noisy[i, 0].numpy(), cmap="viridis", vmin=0.3, vmax=2.5)
        ax.set_title("+ bias plane, uniform noise, 2 % dropout", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
        ax = fig.add_subplot(3, 3, 7 + i, projection="3d")
        _scene_3d(ax, hf, Twc[i], T_wl[i], scene, hits[i], legs[i].reshape(-1).numpy(), cam)
    fig.suptitle("torchref depth camera: 26x30 pinhole, terrain + self-scans (G1 legs)")
    fig.tight_layout()
    path = out_dir / "depth_camera.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return [path]


def _scene_3d(ax, hf, Twc, T_wl, scene, hits, legs, cam):
    c = Twc[:3, 3].numpy()
    x0, y0 = hf.origin_xy_w.tolist()
    s = hf.spacing
    ci, ri = int((c[0] - x0) / s), int((c[1] - y0) / s)
    r0, r1 = max(ri - 30, 0), min(ri + 30, hf.nrow)
    c0, c1 = max(ci - 30, 0), min(ci + 30, hf.ncol)
    X, Y = np.meshgrid(x0 + s * np.arange(c0, c1), y0 + s * np.arange(r0, r1))
    ax.plot_surface(X, Y, hf.heights[r0:r1, c0:c1].numpy(), cmap="gray", alpha=0.5, linewidth=0)
    for k, (V, F) in enumerate(zip(scene.links.vertices, scene.links.faces)):
        Vw = V.numpy() @ T_wl[k, :3, :3].numpy().T + T_wl[k, :3, 3].numpy()
        ax.plot_trisurf(Vw[:, 0], Vw[:, 1], Vw[:, 2], triangles=F.numpy(), color="tab:orange")
    # Frustum: the four corner rays out to 1 m of Z-depth.
    corners = [(0, 0), (0, cam.width - 1), (cam.height - 1, cam.width - 1), (cam.height - 1, 0)]
    dirs = pixel_directions_c(cam, dtype=torch.float64)[0].view(cam.height, cam.width, 3)
    R = Twc[:3, :3].numpy()
    pts = [c + R @ dirs[v, u].numpy() for v, u in corners]
    for p in pts:
        ax.plot(*zip(c, p), color="tab:blue", lw=0.8)
    loop = np.array(pts + pts[:1])
    ax.plot(loop[:, 0], loop[:, 1], loop[:, 2], color="tab:blue", lw=0.8)
    ax.scatter(*hits[~legs].T, s=1, c="tab:green")
    ax.scatter(*hits[legs].T, s=2, c="red")
    ax.set_box_aspect((1, 1, 0.7))
    ax.view_init(elev=25, azim=-120)
    ax.set_title("camera frustum, hits (green), leg hits (red)", fontsize=9)
    ax.tick_params(labelsize=6)


if __name__ == "__main__":
    print(render(pathlib.Path("out")))
