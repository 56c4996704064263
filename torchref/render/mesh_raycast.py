"""Self-scans: batched ray casting against static link meshes moved by per-env link poses.

The paper's identity ``raycast(T M, p, d) = raycast(M, T^-1 p, R^-1 d)``: every link mesh stays
in its own (body) frame; candidate rays are moved into it. To make rays that miss a link cost
almost nothing, each (ray, link) pair is first culled against the link's bounding sphere in the
world frame (three batched matrix products and a few elementwise ops over all pairs), then the
few survivors are moved into the link frame, culled against the link's axis-aligned box there,
and only the rest are intersected with the link's triangles.

The triangle test is written as matrix products: for a triangle with vertex ``v0``, edges
``e1, e2`` and normal ``n = e1 x e2``, the hit parameter is ``t = (n.v0 - n.o) / (n.d)`` and the
barycentric coordinates of the hit are affine in ``o`` and ``d``
(``u = a_u.o + t a_u.d + b_u`` with ``a_u = (e2 x n) / |n|^2``, likewise ``v``). So
``[o | d] @ W`` for a (3, 3F) matrix ``W`` gives every dot product of K candidate rays with the
F triangles in two GEMMs, which MKL / cuBLAS run far faster than elementwise Moller-Trumbore.
Degenerate (zero-area) and padding triangles get ``b_u = -1`` so they can never be hit.
"""

from __future__ import annotations

import contextlib
import functools
from dataclasses import dataclass

import numpy as np
import torch

from torchref.exceptions import ConfigError, RobotModelError, ShapeError, UnknownLinkError
from torchref.robots import g1

G1_SELF_SCAN_LINKS = g1.SELF_OCCLUSION_BODIES
"""The links a G1 self-scan covers by default (:data:`torchref.robots.g1.SELF_OCCLUSION_BODIES`)."""

_BIG = 1e30
# Barycentric slack so that rays through a shared edge hit one of its triangles. The affine form
# u = a_u.o + t a_u.d + b_u cancels terms of size |a_u| |o| (~1e2 for 2 mm triangles 0.3 m away),
# so float32 needs a slack of ~1e-4 (a 0.2 um overlap on such a triangle).
_BARY_EPS = {torch.float32: 2e-4, torch.float64: 1e-9}


@dataclass(frozen=True)
class LinkMeshes:
    """Static triangle meshes of robot links, each in its own link (body) frame.

    Each link's triangles are split into ``C`` compact clusters (recursive median cuts) with
    their own boxes, so a ray that enters a link's box is only tested against the triangles
    of the clusters it enters.

    Attributes:
        names: Link (body) names, in the order of the L axis of link poses.
        W: Per link and cluster, the stacked ``[n ; a_u ; a_v]`` of its triangles (zero-padded to
            Fc per cluster). Shape: (L, C, 3, 3, Fc) (group, coordinate, triangle).
        bias: Per link and cluster ``[-n.v0 ; b_u ; b_v]`` so that ``o @ W + bias`` gives
            ``n.o - n.v0`` and the barycentric offsets. Shape: (L, C, 3, 1, Fc).
        center_l: Bounding-sphere centre per link, link frame. Shape: (L, 3).
        radius: Bounding-sphere radius per link, metres. Shape: (L,).
        box_l: Axis-aligned bounding box per link, link frame, rows (min, max). Shape: (L, 2, 3).
        cluster_box_l: Box of each cluster, link frame (empty clusters: min > max).
            Shape: (L, C, 2, 3).
        vertices: Per link the mesh vertices, link frame (for plots and tests). Shape: (V_l, 3).
        faces: Per link the vertex indices of each triangle. Shape: (F_l, 3).
    """

    names: tuple[str, ...]
    W: torch.Tensor
    bias: torch.Tensor
    center_l: torch.Tensor
    radius: torch.Tensor
    box_l: torch.Tensor
    cluster_box_l: torch.Tensor
    vertices: tuple[torch.Tensor, ...]
    faces: tuple[torch.Tensor, ...]

    @property
    def num_links(self) -> int:
        """Number of links L."""
        return len(self.names)

    @property
    def num_clusters(self) -> int:
        """Triangle clusters per link, C."""
        return int(self.W.shape[1])

    @property
    def max_faces(self) -> int:
        """Largest triangle count of a link."""
        return max(int(f.shape[0]) for f in self.faces)

    def to(self, device=None, dtype=None) -> LinkMeshes:
        """A copy on another device and/or floating dtype."""
        f = lambda x: x.to(device=device, dtype=dtype)  # noqa: E731
        return LinkMeshes(
            names=self.names,
            W=f(self.W),
            bias=f(self.bias),
            center_l=f(self.center_l),
            radius=f(self.radius),
            box_l=f(self.box_l),
            cluster_box_l=f(self.cluster_box_l),
            vertices=tuple(f(v) for v in self.vertices),
            faces=tuple(x.to(device=device) for x in self.faces),
        )


def build_link_meshes(
    names: tuple[str, ...] | list[str],
    meshes: list[tuple[np.ndarray, np.ndarray]],
    *,
    clusters: int = 8,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> LinkMeshes:
    """Precomputes the triangle matrices and bounding volumes of link meshes (one-off).

    Args:
        names: One name per mesh.
        meshes: Per link ``(vertices (V, 3), faces (F, 3))`` in the link frame, metres.
        clusters: Triangle clusters per link (recursive median cuts, see ``_median_split``).
        dtype: Floating dtype of the tables.
        device: Device of the tables.

    Returns:
        The prepared meshes.
    """
    if len(names) != len(meshes) or not meshes:
        raise ConfigError(f"need one mesh per name, got {len(names)} names, {len(meshes)} meshes")
    if clusters < 1:
        raise ConfigError(f"clusters must be >= 1, got {clusters}")
    L, C = len(meshes), int(clusters)
    Fc = max(1, max(-(-int(np.asarray(f).shape[0]) // C) for _, f in meshes))
    W = np.zeros((L, C, 3, 3, Fc))
    bias = np.zeros((L, C, 3, 1, Fc))
    bias[:, :, 1] = -1.0  # padding triangles: u = -1, never hit
    cbox = np.zeros((L, C, 2, 3))
    cbox[:, :, 0], cbox[:, :, 1] = 1.0, -1.0  # empty clusters: an inverted box, never entered
    centers, radii, boxes, verts, faces = [], [], [], [], []
    for i, (V, Fi) in enumerate(meshes):
        V = np.asarray(V, dtype=np.float64)
        Fi = np.asarray(Fi, dtype=np.int64)
        if V.ndim != 2 or V.shape[1] != 3 or Fi.ndim != 2 or Fi.shape[1] != 3:
            raise ShapeError(f"mesh {names[i]!r}: vertices must be (V, 3) and faces (F, 3)")
        if Fi.size and (Fi.min() < 0 or Fi.max() >= len(V)):
            raise ShapeError(f"mesh {names[i]!r}: face indices out of range")
        lo, hi = V.min(0), V.max(0)
        scale = np.maximum(np.abs(V).max(), 1e-9)
        for c, part in enumerate(_median_split(Fi, V[Fi].mean(1), C)):
            if len(part) == 0:
                continue
            v0, v1, v2 = V[part[:, 0]], V[part[:, 1]], V[part[:, 2]]
            e1, e2 = v1 - v0, v2 - v0
            n = np.cross(e1, e2)
            nn = (n * n).sum(-1)
            ok = nn > (1e-12 * scale**2) ** 2
            inv = np.where(ok, 1.0 / np.where(ok, nn, 1.0), 0.0)[:, None]
            a_u = np.cross(e2, n) * inv
            a_v = np.cross(n, e1) * inv
            k = len(part)
            W[i, c, 0, :, :k], W[i, c, 1, :, :k], W[i, c, 2, :, :k] = n.T, a_u.T, a_v.T
            bias[i, c, 0, 0, :k] = -(n * v0).sum(-1)
            # Zero-area triangles keep u = -1 (no hit) instead of dividing by their zero area.
            bias[i, c, 1, 0, :k] = np.where(ok, -(a_u * v0).sum(-1), -1.0)
            bias[i, c, 2, 0, :k] = -(a_v * v0).sum(-1)
            tri = V[part].reshape(-1, 3)
            cbox[i, c] = np.stack([tri.min(0), tri.max(0)])
        ctr = 0.5 * (lo + hi)
        centers.append(ctr)
        radii.append(float(np.sqrt(((V - ctr) ** 2).sum(-1)).max()))
        boxes.append(np.stack([lo, hi]))
        verts.append(torch.as_tensor(V, dtype=dtype, device=device))
        faces.append(torch.as_tensor(Fi, device=device))
    t = lambda x: torch.as_tensor(np.asarray(x), dtype=dtype, device=device)  # noqa: E731
    return LinkMeshes(
        names=tuple(names),
        W=t(W),
        bias=t(bias),
        center_l=t(centers),
        radius=t(radii),
        box_l=t(boxes),
        cluster_box_l=t(cbox),
        vertices=tuple(verts),
        faces=tuple(faces),
    )


def _median_split(faces: np.ndarray, centroids: np.ndarray, parts: int) -> list[np.ndarray]:
    """Splits triangles into ``parts`` compact groups: recursive median cuts of the centroids
    along their widest axis (a flat BVH). Compact groups matter because the camera looks down
    the legs' long axis: slices along it would each be crossed by the same ray."""
    if parts <= 1 or len(faces) <= 1:
        return [faces] + [faces[:0]] * (parts - 1)
    axis = int(np.argmax(centroids.max(0) - centroids.min(0)))
    order = np.argsort(centroids[:, axis], kind="stable")
    left = parts // 2
    cut = int(round(len(faces) * left / parts))
    a, b = order[:cut], order[cut:]
    return _median_split(faces[a], centroids[a], left) + _median_split(
        faces[b], centroids[b], parts - left
    )


def g1_link_geometry(
    link_names: tuple[str, ...] = G1_SELF_SCAN_LINKS, model=None
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Full-resolution link meshes of the G1 in their body frames, as MuJoCo compiles them.

    MuJoCo re-centres mesh vertices on the mesh's inertial frame and folds that offset into
    ``geom_pos`` / ``geom_quat``; the vertices are therefore taken from the compiled model and
    moved by the geom's pose in its body, which reproduces what ``mj_ray`` casts against. The
    visual mesh geom of each body is used (the ankle roll link has no collision mesh).

    Args:
        link_names: Body names.
        model: A compiled ``mujoco.MjModel`` of the G1 (default: ``g1.xml``).

    Returns:
        Per link ``(vertices (V, 3), faces (F, 3))`` in the body frame.
    """
    import mujoco

    from torchref.robots.g1 import mjcf_path

    if model is None:
        model = mujoco.MjModel.from_xml_path(str(mjcf_path("g1.xml")))
    out = []
    for name in link_names:
        bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
        if bid < 0:
            raise UnknownLinkError(f"no body named {name!r} in the G1 model")
        gid = _link_mesh_geom(model, bid)
        if gid is None:
            raise RobotModelError(f"body {name!r} has no mesh geom")
        mid = model.geom_dataid[gid]
        va, vn = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
        fa, fn = model.mesh_faceadr[mid], model.mesh_facenum[mid]
        V = model.mesh_vert[va : va + vn].astype(np.float64)
        Fc = model.mesh_face[fa : fa + fn].astype(np.int64)
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, model.geom_quat[gid])
        out.append((V @ R.reshape(3, 3).T + model.geom_pos[gid], Fc))
    return out


def _link_mesh_geom(model, body_id: int) -> int | None:
    """The body's mesh geom, preferring the visual group (2), else its first mesh geom."""
    import mujoco

    cands = [
        g
        for g in range(model.ngeom)
        if model.geom_bodyid[g] == body_id and model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH
    ]
    if not cands:
        return None
    visual = [g for g in cands if model.geom_group[g] == 2]
    return (visual or cands)[0]


def simplify_mesh(
    vertices: np.ndarray, faces: np.ndarray, max_faces: int, method: str = "quadric"
) -> tuple[np.ndarray, np.ndarray]:
    """Reduces a mesh to at most ``max_faces`` triangles with trimesh.

    Args:
        vertices: Shape: (V, 3).
        faces: Shape: (F, 3).
        max_faces: Target triangle count.
        method: ``"quadric"``: trimesh's quadric decimation (``fast_simplification``), per
            connected component with a face budget proportional to its area (decimating a
            multi-part mesh at once stalls far above the target, e.g. 1190 faces for the knee at
            a target of 256); a part that still exceeds its budget is replaced by its convex hull.
            Falls back to the convex hull when ``fast_simplification`` is missing. ``"hull"``:
            the convex hull of the whole mesh.

    Returns:
        ``(vertices, faces)`` of the simplified mesh: at most ``max_faces`` triangles with
        ``"quadric"`` (checked for the G1 links at 128 and 256); a convex hull that quadric
        decimation cannot bring below the target keeps more.
    """
    import trimesh

    if max_faces < 4:
        raise ConfigError(f"max_faces must be >= 4, got {max_faces}")
    if method not in ("quadric", "hull"):
        raise ConfigError(f"method must be 'quadric' or 'hull', got {method!r}")
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=True)
    if len(mesh.faces) <= max_faces:
        return np.asarray(mesh.vertices), np.asarray(mesh.faces)
    out = None
    if method == "quadric":
        with contextlib.suppress(ImportError, ModuleNotFoundError):
            out = _decimate_parts(mesh, max_faces)
    if out is None or len(out.faces) > max_faces:
        out = _decimate(mesh.convex_hull, max_faces).convex_hull
    return np.asarray(out.vertices), np.asarray(out.faces)


def _decimate(mesh, target: int):
    """Quadric decimation to ``target`` faces, the convex hull when it stalls above it."""
    if len(mesh.faces) <= target:
        return mesh
    out = mesh
    with contextlib.suppress(ImportError, ModuleNotFoundError):
        out = mesh.simplify_quadric_decimation(face_count=target)
    if len(out.faces) > target:
        out = mesh.convex_hull
        if len(out.faces) > target:
            with contextlib.suppress(ImportError, ModuleNotFoundError):
                # Decimation moves vertices inwards; the hull of what is left is convex again.
                out = out.simplify_quadric_decimation(face_count=target).convex_hull
    return out


def _decimate_parts(mesh, max_faces: int):
    import trimesh

    parts = mesh.split(only_watertight=False)
    if len(parts) <= 1:
        return _decimate(mesh, max_faces)
    area = np.array([p.area for p in parts])
    budget = np.maximum(8, np.floor(max_faces * area / area.sum())).astype(int)
    # Trim the largest budgets until the total fits.
    while budget.sum() > max_faces and budget.max() > 8:
        budget[budget.argmax()] -= 1
    return trimesh.util.concatenate([_decimate(p, int(b)) for p, b in zip(parts, budget)])


def load_g1_link_meshes(
    link_names: tuple[str, ...] = G1_SELF_SCAN_LINKS,
    max_faces: int | None = 256,
    method: str = "quadric",
    *,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> LinkMeshes:
    """The G1's self-occlusion link meshes, simplified with trimesh, ready for ray casting.

    Args:
        link_names: Body names (default: hip roll, hip yaw, knee, ankle roll; both legs).
        max_faces: Triangles per link after simplification; ``None`` keeps full resolution.
        method: Simplification method, see :func:`simplify_mesh`.
        dtype: Floating dtype of the tables.
        device: Device of the tables.
    """
    cached = _g1_link_geometry_cached(tuple(link_names), max_faces, method)
    geo = [(V.copy(), Fc.copy()) for V, Fc in cached]  # callers never share the cached arrays
    return build_link_meshes(tuple(link_names), geo, dtype=dtype, device=device)


@functools.lru_cache(maxsize=8)
def _g1_link_geometry_cached(
    link_names: tuple[str, ...], max_faces: int | None, method: str
) -> list[tuple[np.ndarray, np.ndarray]]:
    """:func:`g1_link_geometry`, simplified, once per process and arguments: parsing the MJCF
    with its meshes and decimating them takes ~2 s, and every env with a depth camera (tests,
    notebooks, evaluations) asks for the same links."""
    geo = g1_link_geometry(link_names)
    if max_faces is not None:
        geo = [simplify_mesh(V, Fc, max_faces, method) for V, Fc in geo]
    return geo


def raycast_links(
    meshes: LinkMeshes,
    T_wl: torch.Tensor,
    origins_w: torch.Tensor,
    dirs_w: torch.Tensor,
    t_max: torch.Tensor | float,
    *,
    chunk: int = 4096,
) -> torch.Tensor:
    """First hit parameter of rays against posed link meshes (unchecked fast path).

    Triangles are two-sided. Candidate pairs are compacted with ``nonzero`` (one host sync).

    Args:
        meshes: Static link meshes, link frames.
        T_wl: Link poses, world frame, in the order of ``meshes.names``. Shape: (B, L, 4, 4).
        origins_w: Ray origins, world frame. Shape: (B, N, 3).
        dirs_w: Ray directions, world frame (any nonzero length). Shape: (B, N, 3).
        t_max: Largest ray parameter of interest (e.g. the terrain hit). Shape: (B, N) or scalar.
        chunk: Candidate rays per triangle GEMM (bounds memory to chunk x 3F floats).

    Returns:
        Ray parameter of the first hit in ``[0, t_max]``, ``inf`` where there is none (also
        for non-finite rays or poses). Shape: (B, N).
    """
    B, N = origins_w.shape[:2]
    L = meshes.num_links
    dtype, device = origins_w.dtype, origins_w.device
    t_max = torch.as_tensor(t_max, dtype=dtype, device=device).expand(B, N)
    out = torch.full((B * N,), float("inf"), dtype=dtype, device=device)
    R = T_wl[..., :3, :3]
    p = T_wl[..., :3, 3]
    c_w = (R @ meshes.center_l[None, :, :, None]).squeeze(-1) + p  # (B, L, 3)
    # Ray-segment vs sphere over all (ray, link) pairs, via batched dot products.
    o, d = origins_w, dirs_w
    cd = c_w @ d.transpose(1, 2)  # (B, L, N)
    od = (o * d).sum(-1)[:, None, :]  # (B, 1, N)
    co = c_w @ o.transpose(1, 2)
    cc = (c_w * c_w).sum(-1)[..., None]
    oo = (o * o).sum(-1)[:, None, :]
    dd = (d * d).sum(-1)[:, None, :].clamp(min=1e-30)
    wd = cd - od  # (c - o).d
    ww = cc - 2.0 * co + oo  # |c - o|^2
    ts = torch.minimum((wd / dd).clamp(min=0.0), t_max[:, None, :].clamp(min=0.0))
    dist2 = ww - 2.0 * ts * wd + ts * ts * dd
    r2 = (meshes.radius * meshes.radius)[None, :, None]
    # Pairs ordered by link so that each link's candidates are contiguous.
    cand = (dist2 <= r2).permute(1, 0, 2).nonzero()  # (K, 3): link, env, ray
    if cand.shape[0] == 0:
        return out.view(B, N)
    li, bi, ni = cand[:, 0], cand[:, 1], cand[:, 2]
    Rc = R[bi, li]  # (K, 3, 3)
    # Into the link frame: o_l = R^T (o - p), d_l = R^T d (row vectors: x @ R).
    o_l = ((o[bi, ni] - p[bi, li])[:, None, :] @ Rc).squeeze(1)
    d_l = (d[bi, ni][:, None, :] @ Rc).squeeze(1)
    tm = t_max[bi, ni]
    # Slab test against the link's box (link frame).
    box = meshes.box_l[li]
    inv = 1.0 / torch.where(d_l == 0, torch.full_like(d_l, 1.0 / _BIG), d_l)
    ta = (box[:, 0] - o_l) * inv
    tb = (box[:, 1] - o_l) * inv
    t_in = torch.minimum(ta, tb).amax(-1).clamp(min=0.0)
    t_out = torch.minimum(torch.maximum(ta, tb).amin(-1), tm)
    keep = (t_in <= t_out).nonzero().squeeze(1)
    if keep.shape[0] == 0:
        return out.view(B, N)
    li, o_l, d_l, tm = li[keep], o_l[keep], d_l[keep], tm[keep]
    flat = (bi * N + ni)[keep]
    inv = inv[keep]
    # Second level: the clusters' boxes (K, C); only entered clusters are intersected.
    cb = meshes.cluster_box_l[li]  # (K, C, 2, 3)
    ta = (cb[:, :, 0] - o_l[:, None]) * inv[:, None]
    tb = (cb[:, :, 1] - o_l[:, None]) * inv[:, None]
    c_in = torch.minimum(ta, tb).amax(-1).clamp(min=0.0)
    c_out = torch.minimum(torch.maximum(ta, tb).amin(-1), tm[:, None])
    C = meshes.num_clusters
    pair = (c_in <= c_out).nonzero()  # (P, 2): candidate, cluster
    if pair.shape[0] == 0:
        return out.view(B, N)
    k, c = pair[:, 0], pair[:, 1]
    group = li[k] * C + c
    order = torch.argsort(group, stable=True)
    k, group = k[order], group[order]
    counts = torch.bincount(group, minlength=L * C).tolist()
    Wf = meshes.W.flatten(0, 1)
    bf = meshes.bias.flatten(0, 1)
    t_pair = torch.empty(k.shape[0], dtype=dtype, device=device)
    start = 0
    for g, count in enumerate(counts):
        stop = start + count
        for s in range(start, stop, chunk):
            e = min(s + chunk, stop)
            t_pair[s:e] = _hit_triangles(o_l[k[s:e]], d_l[k[s:e]], Wf[g], bf[g])
        start = stop
    t_pair = torch.where(t_pair <= tm[k], t_pair, torch.full_like(t_pair, float("inf")))
    out.scatter_reduce_(0, flat[k], t_pair, reduce="amin")
    return out.view(B, N)


def _hit_triangles(o: torch.Tensor, d: torch.Tensor, W: torch.Tensor, bias: torch.Tensor):
    """Nearest two-sided hit (t >= 0) of K rays with one cluster's Fc triangles; inf if none.

    Args:
        o: Ray origins, link frame. Shape: (K, 3).
        d: Ray directions, link frame. Shape: (K, 3).
        W: ``[n ; a_u ; a_v]``. Shape: (3, 3, Fc).
        bias: ``[-n.v0 ; b_u ; b_v]``. Shape: (3, 1, Fc).

    Returns:
        Hit parameters. Shape: (K,).
    """
    # Group-major products keep each of the three (K, Fc) blocks contiguous.
    P = torch.baddbmm(bias, o[None].expand(3, -1, -1), W)  # n.o - n.v0, a_u.o + b_u, a_v.o + b_v
    Q = torch.matmul(d[None], W)  # n.d, a_u.d, a_v.d
    t = -P[0] / Q[0]
    u = torch.addcmul(P[1], t, Q[1])
    v = torch.addcmul(P[2], t, Q[2])
    eps = _BARY_EPS.get(t.dtype, 1e-3)
    viol = (
        (-u - eps).clamp_(min=0.0)
        + (-v - eps).clamp_(min=0.0)
        + (u + v - 1.0 - eps).clamp_(min=0.0)
        + (-t).clamp_(min=0.0)
    )
    cand = torch.nan_to_num_(
        t + viol * _BIG, nan=float("inf"), posinf=float("inf"), neginf=float("inf")
    )
    return cand.amin(dim=1)
