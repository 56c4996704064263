"""The G1 in a viser scene: one decimated mesh per body from the MJCF's STL files, posed from FK.

Meshes: each body's visual geoms (MJCF group 2) are read from the compiled MuJoCo model (the
same STL files, already placed in the geom frame by MuJoCo's compiler), merged per body in the
body frame, and decimated with trimesh's quadric simplification so a software-WebGL browser
stays responsive (the full model has ~350k visual triangles). Decimation takes a few seconds, so
the result is cached on disk (``$XDG_CACHE_HOME/torchref``, keyed by the model file and target).

Posing: a viser frame per body; :meth:`RobotView.set_poses` writes body poses (from
:class:`torchref.kinematics.G1Kinematics` forward kinematics, computed in one batch for all
frames of a rollout) into those frames, so an animation tick only moves ~30 scene nodes.
"""

from __future__ import annotations

import functools
import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
import trimesh
import viser
import viser.transforms as vtf

from torchref.robots import g1

VISUAL_GROUP = 2
"""MJCF geom group of the G1's visual meshes (group 3 holds the collision copies)."""

FACES_PER_BODY = 700
"""Target triangles per body after decimation (bodies with fewer keep theirs)."""


@dataclass(frozen=True)
class BodyMesh:
    """A body's merged visual mesh in its body frame.

    Attributes:
        body: MuJoCo body name.
        vertices_b: Vertices in the body frame. Shape: (V, 3).
        faces: Triangles. Shape: (F, 3).
        rgb: Display colour, 0-255.
    """

    body: str
    vertices_b: np.ndarray
    faces: np.ndarray
    rgb: tuple[int, int, int]


def _quat_rotate(q_wxyz: np.ndarray, v: np.ndarray) -> np.ndarray:
    R = vtf.SO3(np.asarray(q_wxyz, dtype=np.float64)).as_matrix()
    return v @ R.T


def _cache_path(faces_per_body: int) -> Path:
    src = g1.mjcf_path("g1.xml")
    stat = src.stat()
    key = hashlib.sha1(f"{src}:{stat.st_size}:{stat.st_mtime_ns}:{faces_per_body}".encode())
    root = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "torchref"
    return root / f"g1_meshes_{key.hexdigest()[:16]}.npz"


@functools.lru_cache(maxsize=4)
def g1_body_meshes(faces_per_body: int = FACES_PER_BODY) -> tuple[BodyMesh, ...]:
    """Merged, decimated visual meshes of every G1 body that has one (cached in memory and on
    disk)."""
    path = _cache_path(faces_per_body)
    if path.exists():
        try:
            with np.load(path) as data:
                names = [str(n) for n in data["names"]]
                return tuple(
                    BodyMesh(n, data[f"v_{i}"], data[f"f_{i}"], tuple(map(int, data[f"c_{i}"])))
                    for i, n in enumerate(names)
                )
        except (OSError, KeyError, ValueError):
            pass  # a corrupt or partial cache file: rebuild it below
    meshes = _build_body_meshes(faces_per_body)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {"names": np.array([m.body for m in meshes])}
        for i, m in enumerate(meshes):
            arrays[f"v_{i}"], arrays[f"f_{i}"], arrays[f"c_{i}"] = m.vertices_b, m.faces, m.rgb
        tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
        np.savez(tmp, **arrays)
        tmp.replace(path)
    except OSError:
        pass  # read-only home: keep the in-memory copy only
    return meshes


def _build_body_meshes(faces_per_body: int) -> tuple[BodyMesh, ...]:
    model = g1.load_model()
    per_body: dict[int, list[trimesh.Trimesh]] = {}
    for gid in range(model.ngeom):
        if model.geom_type[gid] != mujoco.mjtGeom.mjGEOM_MESH:
            continue
        if model.geom_group[gid] != VISUAL_GROUP:
            continue
        mid = model.geom_dataid[gid]
        v0, nv = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
        f0, nf = model.mesh_faceadr[mid], model.mesh_facenum[mid]
        verts = model.mesh_vert[v0 : v0 + nv].astype(np.float64)
        faces = model.mesh_face[f0 : f0 + nf].astype(np.int64)
        verts = _quat_rotate(model.geom_quat[gid], verts) + model.geom_pos[gid]
        per_body.setdefault(int(model.geom_bodyid[gid]), []).append(
            trimesh.Trimesh(verts, faces, process=False)
        )
    out = []
    for bid, parts in sorted(per_body.items()):
        mesh = trimesh.util.concatenate(parts)
        if len(mesh.faces) > faces_per_body:
            mesh = mesh.simplify_quadric_decimation(face_count=faces_per_body)
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, bid)
        # Unitree's look: dark links, a lighter torso and pelvis.
        light = name in ("pelvis", "torso_link") or "shoulder" in name or "hip_pitch" in name
        rgb = (205, 208, 214) if light else (70, 74, 82)
        out.append(BodyMesh(name, np.asarray(mesh.vertices), np.asarray(mesh.faces), rgb))
    return tuple(out)


def matrices_to_wxyz_xyz(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split homogeneous transforms into (wxyz quaternions, translations).

    Args:
        T: Transforms. Shape: (..., 4, 4).

    Returns:
        ``(wxyz (..., 4), xyz (..., 3))``.
    """
    T = np.asarray(T, dtype=np.float64)
    lead = T.shape[:-2]
    wxyz = vtf.SO3.from_matrix(T[..., :3, :3].reshape(-1, 3, 3)).wxyz.reshape(*lead, 4)
    return wxyz, T[..., :3, 3].copy()


class RobotView:
    """A posable G1 under ``root`` in a viser scene.

    Args:
        scene: The server's scene API.
        root: Scene path of this robot, e.g. ``"/reference/env0/robot"``.
        opacity: Mesh opacity (None: opaque).
    """

    def __init__(self, scene: viser.SceneApi, root: str, opacity: float | None = None) -> None:
        self.root = root
        self.frames: dict[str, viser.FrameHandle] = {}
        self.root_frame = scene.add_frame(root, show_axes=False)
        for mesh in g1_body_meshes():
            frame = scene.add_frame(f"{root}/{mesh.body}", show_axes=False)
            scene.add_mesh_simple(
                f"{root}/{mesh.body}/mesh",
                mesh.vertices_b,
                mesh.faces,
                color=mesh.rgb,
                opacity=opacity,
                flat_shading=False,
            )
            self.frames[mesh.body] = frame

    @property
    def bodies(self) -> tuple[str, ...]:
        """Names of the posed bodies."""
        return tuple(self.frames)

    def set_poses(self, wxyz: dict[str, np.ndarray], xyz: dict[str, np.ndarray]) -> None:
        """Move every body frame (world poses; bodies missing from the dicts stay put).

        Args:
            wxyz: Body name to orientation quaternion. Shape: (4,) each.
            xyz: Body name to position. Shape: (3,) each.
        """
        for name, frame in self.frames.items():
            if name in wxyz:
                frame.wxyz = wxyz[name]
                frame.position = xyz[name]

    @property
    def visible(self) -> bool:
        return self.root_frame.visible

    @visible.setter
    def visible(self, value: bool) -> None:
        self.root_frame.visible = bool(value)
