"""Self-scan ray casting: the T^-1 identity, trimesh parity, G1 link geometry, degenerate input."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from torchref.render import (
    G1_SELF_SCAN_LINKS,
    build_link_meshes,
    g1_link_geometry,
    load_g1_link_meshes,
    raycast_links,
    simplify_mesh,
)
from torchref.robots import g1


def _random_rotation(g: torch.Generator, n: int) -> torch.Tensor:
    q = torch.randn(n, 4, generator=g, dtype=torch.float64)
    q = q / q.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        -1,
    ).view(n, 3, 3)  # fmt: skip


def _meshes():
    box = trimesh.creation.box(extents=(0.2, 0.1, 0.3))
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.12)
    sphere.apply_translation((0.05, -0.02, 0.1))
    return [(box.vertices, box.faces), (sphere.vertices, sphere.faces)]


def _rays(g, B, N, spread=0.08):
    o = torch.randn(B, N, 3, generator=g, dtype=torch.float64) * 0.05 + torch.tensor(
        [0.0, 0.0, 1.0]
    )
    target = torch.randn(B, N, 3, generator=g, dtype=torch.float64) * spread
    return o, target - o


def test_self_scan_identity_random_transforms(device):
    # raycast(T M, p, d) == raycast(M, T^-1 p, R^-1 d): casting into static link meshes moved by
    # T equals casting into meshes whose vertices were moved by T beforehand (identity poses).
    g = torch.Generator().manual_seed(0)
    B, N = 3, 400
    meshes = _meshes()
    R = _random_rotation(g, B * 2).view(B, 2, 3, 3)
    T = torch.eye(4, dtype=torch.float64).repeat(B, 2, 1, 1)
    T[..., :3, :3] = R
    T[..., :3, 3] = torch.randn(B, 2, 3, generator=g, dtype=torch.float64) * 0.1
    o, d = _rays(g, B, N)
    static = build_link_meshes(("box", "sphere"), meshes, dtype=torch.float64, device=device)
    t_moved = raycast_links(static, T.to(device), o.to(device), d.to(device), 10.0).cpu()
    ident = torch.eye(4, dtype=torch.float64).repeat(1, 2, 1, 1)
    for b in range(B):
        pre = [
            (V @ T[b, i, :3, :3].numpy().T + T[b, i, :3, 3].numpy(), F)
            for i, (V, F) in enumerate(meshes)
        ]
        moved = build_link_meshes(("box", "sphere"), pre, dtype=torch.float64, device=device)
        t_pre = raycast_links(
            moved, ident.to(device), o[b : b + 1].to(device), d[b : b + 1].to(device), 10.0
        ).cpu()
        assert int(torch.isfinite(t_pre).sum()) > N // 10
        assert torch.equal(torch.isfinite(t_pre[0]), torch.isfinite(t_moved[b]))
        hit = torch.isfinite(t_pre[0])
        torch.testing.assert_close(t_moved[b][hit], t_pre[0][hit], atol=1e-5, rtol=0)


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-9), (torch.float32, 1e-5)])
def test_matches_trimesh_ray_intersector(device, dtype, tol):
    g = torch.Generator().manual_seed(1)
    meshes = _meshes()
    o, d = _rays(g, 1, 600)
    static = build_link_meshes(("box", "sphere"), meshes, dtype=dtype, device=device)
    T = torch.eye(4, dtype=dtype).repeat(1, 2, 1, 1).to(device)
    t = raycast_links(static, T, o.to(device, dtype), d.to(device, dtype), 10.0)[0].double().cpu()
    scene = trimesh.util.concatenate([trimesh.Trimesh(V, F) for V, F in meshes])
    dn = d[0].numpy() / np.linalg.norm(d[0].numpy(), axis=1, keepdims=True)
    locs, idx, _ = trimesh.ray.ray_triangle.RayMeshIntersector(scene).intersects_location(
        o[0].numpy(), dn, multiple_hits=True
    )
    ref = np.full(600, np.inf)
    dist = np.einsum("ij,ij->i", locs - o[0].numpy()[idx], dn[idx])
    np.minimum.at(ref, idx, dist / np.linalg.norm(d[0].numpy(), axis=1)[idx])
    ref = torch.from_numpy(ref)
    assert torch.equal(torch.isfinite(t), torch.isfinite(ref))
    hit = torch.isfinite(ref)
    assert int(hit.sum()) > 100
    err = (t[hit] - ref[hit]).abs() * d[0][hit].norm(dim=-1)
    assert float(err.max()) <= tol


def test_degenerate_and_parallel(device):
    # One zero-area triangle (repeated vertex), one sliver with collinear vertices, one proper
    # triangle in z = 0; rays parallel to its plane, in its plane, and through its inside.
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 2, 0], [3, 3, 0], [4, 4, 0.0]])
    F = np.array([[0, 1, 1], [3, 4, 5], [0, 1, 2]])
    m = build_link_meshes(("tri",), [(V, F)], dtype=torch.float64, device=device)
    o = torch.tensor(
        [[[0.2, 0.2, 1.0], [0.2, 0.2, 0.5], [-1.0, 0.2, 0.0], [2.5, 2.5, 1.0], [0.5, 0.0, 1.0]]],
        dtype=torch.float64, device=device,
    )  # fmt: skip
    d = torch.tensor(
        [[[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 0.0, -2.0]]],
        dtype=torch.float64, device=device,
    )  # fmt: skip
    t = raycast_links(m, torch.eye(4, dtype=torch.float64, device=device)[None, None], o, d, 10.0)
    t = t[0].cpu()
    assert not bool(torch.isnan(t).any())
    assert float(t[0]) == pytest.approx(1.0)
    assert t[1] == float("inf")  # parallel, above the plane
    assert t[2] == float("inf")  # in the plane: no transversal hit
    assert t[3] == float("inf")  # only the degenerate sliver is below
    assert float(t[4]) == pytest.approx(0.5)  # on the shared edge y = 0, t in units of |d|


def test_nan_poses_miss(device):
    m = build_link_meshes(("box",), _meshes()[:1], dtype=torch.float32, device=device)
    g = torch.Generator().manual_seed(2)
    o, d = _rays(g, 2, 50)
    T = torch.eye(4).repeat(2, 1, 1, 1)
    T[0, 0, 0, 3] = float("nan")
    t = raycast_links(m, T.to(device), o.float().to(device), d.float().to(device), 10.0).cpu()
    assert bool(torch.isinf(t[0]).all())
    assert bool(torch.isfinite(t[1]).any())


def test_g1_links_are_the_canonical_self_occlusion_bodies():
    assert G1_SELF_SCAN_LINKS == g1.SELF_OCCLUSION_BODIES


def test_simplified_links_stay_close_to_full_meshes():
    # Quadric decimation to 256 faces: sampled points of the simplified surface lie within a few
    # mm of the full mesh (median) and within 3 cm at the 95th percentile (measured: hip yaw
    # 2.5 cm, the knee's small inner parts become convex hulls) -- below one 26x30 pixel's
    # footprint (~4 cm at 1 m).
    full = g1_link_geometry(G1_SELF_SCAN_LINKS[:4])
    simp = load_g1_link_meshes(G1_SELF_SCAN_LINKS[:4], max_faces=256, dtype=torch.float64)
    assert simp.max_faces <= 256
    for (V, F), Vs, Fs in zip(full, simp.vertices, simp.faces):
        assert len(V) > len(Vs)
        ms = trimesh.Trimesh(Vs.numpy(), Fs.numpy())
        pts, _ = trimesh.sample.sample_surface(ms, 400, seed=0)
        _, dist, _ = trimesh.proximity.closest_point(trimesh.Trimesh(V, F), pts)
        assert float(np.median(dist)) < 2.5e-3
        assert float(np.percentile(dist, 95)) < 3e-2
    hull_v, hull_f = simplify_mesh(*full[0], max_faces=64, method="hull")
    assert len(hull_f) < len(full[0][1]) // 10 and trimesh.Trimesh(hull_v, hull_f).is_convex
