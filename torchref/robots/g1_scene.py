"""The simulated model: the G1 with primitive collisions (``scene_mjx.xml``) on a terrain.

``scene_mjx.xml`` collides nothing by ``contype``/``conaffinity`` (every robot geom has 0): all
contacts are explicit ``<pair>``s with a geom named ``floor``. A terrain heightfield therefore
replaces the floor *in every pair* (same friction, solref and condim), and the plane is removed.

The scene's IMU sensors are replaced by the frames the environment needs, so that both backends
return them with the state after each step (MuJoCo computes them in the same physics pass as the
contacts; a separate torch FK of the same qpos would repeat that work on the hot path):

* ``{left,right}_foot_{pos,quat,linvel}``: sole frames, world frame: added sites
  ``{left,right}_sole`` at ``g1.SOLE_OFFSET_B`` in the ankle-roll links (the sole convention of
  :mod:`torchref.robots.g1`; the scene's own ``*_foot`` sites sit 4 cm further forward);
* ``com_pos`` / ``com_linvel``: whole-body CoM (subtree of the pelvis), world frame;
* ``{body}_pos`` / ``{body}_quat`` for the torso (camera mount) and the self-occlusion links;
* ``left_foot_contact`` / ``right_foot_contact``: number of contacts of each foot with the
  ground; ``self_contact``: number of contacts inside the robot.

:func:`sensor_slices` gives each sensor's slice of ``sensordata``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from torchref.exceptions import RobotModelError
from torchref.robots import g1
from torchref.terrain.heightfield import HeightField
from torchref.terrain.mujoco_terrain import add_heightfield

# The sole offset of torchref.robots.g1 (spheres of g1.xml) also holds here: scene_mjx.xml's foot
# capsules have their lowest points at z = -0.025 - 0.01 = -0.035 in the ankle-roll frame.
DEFAULT_KEY = "knees_bent"
"""Keyframe used as the default pose (action offsets are relative to its joint angles)."""


@dataclass(frozen=True)
class ModelInfo:
    """Numbers of a built model the environment needs (host numpy arrays)."""

    default_qpos: np.ndarray
    """Default pose ``qpos`` (the ``knees_bent`` keyframe), standing on z = 0. Shape: (36,)."""
    kp: np.ndarray
    """Position-actuator stiffness per joint. Shape: (29,)."""
    kd: np.ndarray
    """Position-actuator damping per joint. Shape: (29,)."""
    joint_range: np.ndarray
    """Joint limits (lower, upper). Shape: (29, 2)."""
    torque_limit: np.ndarray
    """Actuator force limits. Shape: (29,)."""
    joint_names: tuple[str, ...]
    """Hinge joint names in qpos order."""
    standing_height: float
    """Pelvis height above the ground with the default pose and the soles on the ground (m)."""


def build_model(
    terrain: HeightField | None = None,
    *,
    timestep: float = 0.005,
    iterations: int | None = None,
    ls_iterations: int | None = None,
    contacts: str = "full",
    edit: Callable[[mujoco.MjSpec], None] | None = None,
) -> mujoco.MjModel:
    """Compile the G1 (primitive collisions) on ``terrain`` (None: the flat plane).

    Args:
        terrain: Heightfield compiled as the ground; feet, hands, shins, ... touch it through
            the scene's contact pairs.
        timestep: Physics step in seconds (0.005 s = 200 Hz).
        iterations: Solver iterations (None keeps the scene's).
        ls_iterations: Line-search iterations (None keeps the scene's).
        contacts: ``"full"`` keeps every contact pair of the scene; ``"feet_only"`` keeps the
            feet-ground, feet-feet, feet-shin and hand-thigh/hip pairs (MuJoCo Playground's
            ``g1_mjx_feetonly.xml`` choice): falls are then detected by the env's height and tilt
            terminations, not by a knee or a hand hitting the ground; ``"feet_shins"`` adds the
            shin-ground pairs (terrain training: a shin meets a stair edge).
        edit: Called with the finished spec just before it compiles (e.g. to add obstacles).

    Returns:
        The compiled model.
    """
    try:
        spec = mujoco.MjSpec.from_file(str(g1.mjcf_path("scene_mjx.xml")))
    except Exception as err:  # mujoco raises plain ValueError
        raise RobotModelError(f"cannot load scene_mjx.xml: {err}") from err
    spec.meshdir = str(g1.mesh_dir())
    spec.option.timestep = timestep
    if iterations is not None:
        spec.option.iterations = iterations
    if ls_iterations is not None:
        spec.option.ls_iterations = ls_iterations
    if contacts in ("feet_only", "feet_shins"):
        shins = contacts == "feet_shins"
        for pair in list(spec.pairs):
            if not _feet_only_pair(pair.geomname1, pair.geomname2, shins):
                spec.delete(pair)
    elif contacts != "full":
        raise RobotModelError(
            f"contacts must be 'full', 'feet_only' or 'feet_shins', got {contacts!r}"
        )
    ground = "floor"
    if terrain is not None:
        add_heightfield(spec, terrain, name="terrain", contype=0, conaffinity=0)
        for pair in spec.pairs:
            if pair.geomname1 == "floor":
                pair.geomname1 = "terrain"
            if pair.geomname2 == "floor":
                pair.geomname2 = "terrain"
        spec.delete(spec.geom("floor"))
        ground = "terrain"
    for sensor in list(spec.sensors):
        spec.delete(sensor)
    for side, body in zip(("left", "right"), g1.FOOT_BODIES):
        site = spec.body(body).add_site()
        site.name, site.pos = f"{side}_sole", list(g1.SOLE_OFFSET_B)
    _add_frame_sensors(spec)
    for side, body in zip(("left", "right"), g1.FOOT_BODIES):
        s = spec.add_sensor()
        s.name = f"{side}_foot_contact"
        s.type = mujoco.mjtSensor.mjSENS_CONTACT
        s.objtype = mujoco.mjtObj.mjOBJ_BODY
        s.objname = body
        s.reftype = mujoco.mjtObj.mjOBJ_GEOM
        s.refname = ground
        s.intprm = [1, 0, 1] + [0] * (len(s.intprm) - 3)  # data: found; reduce: none; num: 1
    s = spec.add_sensor()
    s.name = "self_contact"
    s.type = mujoco.mjtSensor.mjSENS_CONTACT
    s.objtype = mujoco.mjtObj.mjOBJ_XBODY
    s.objname = "pelvis"
    s.reftype = mujoco.mjtObj.mjOBJ_XBODY
    s.refname = "pelvis"
    s.intprm = [1, 0, 1] + [0] * (len(s.intprm) - 3)
    if edit is not None:
        edit(spec)
    try:
        return spec.compile()
    except Exception as err:
        raise RobotModelError(f"cannot compile the G1 scene: {err}") from err


def _feet_only_pair(geom1: str, geom2: str, shins_on_ground: bool = False) -> bool:
    """Whether a contact pair survives ``contacts="feet_only"``: a foot against the ground or
    the other leg, the shins against each other, a hand against its thigh or hip; with
    ``shins_on_ground`` (``"feet_shins"``) also a shin against the ground, so a stair edge
    stops a shin as it does in the full scene."""
    names = {geom1, geom2}
    foot = any("foot" in g for g in names)
    if foot:
        return True
    if shins_on_ground and "floor" in names and any("shin" in g for g in names):
        return True
    if names == {"left_shin_collision", "right_shin_collision"}:
        return True
    return any("hand" in g for g in names) and any(("thigh" in g or "hip" in g) for g in names)


def _add_frame_sensors(spec: mujoco.MjSpec) -> None:
    S, O = mujoco.mjtSensor, mujoco.mjtObj

    def add(name, typ, objtype, objname):
        s = spec.add_sensor()
        s.name, s.type, s.objtype, s.objname = name, typ, objtype, objname

    for side in ("left", "right"):
        add(f"{side}_foot_pos", S.mjSENS_FRAMEPOS, O.mjOBJ_SITE, f"{side}_sole")
        add(f"{side}_foot_quat", S.mjSENS_FRAMEQUAT, O.mjOBJ_SITE, f"{side}_sole")
        add(f"{side}_foot_linvel", S.mjSENS_FRAMELINVEL, O.mjOBJ_SITE, f"{side}_sole")
    add("com_pos", S.mjSENS_SUBTREECOM, O.mjOBJ_BODY, "pelvis")
    add("com_linvel", S.mjSENS_SUBTREELINVEL, O.mjOBJ_BODY, "pelvis")
    for body in g1.FRAME_BODIES:
        add(f"{body}_pos", S.mjSENS_FRAMEPOS, O.mjOBJ_XBODY, body)
        add(f"{body}_quat", S.mjSENS_FRAMEQUAT, O.mjOBJ_XBODY, body)


def sensor_slices(model: mujoco.MjModel) -> dict[str, slice]:
    """Slice of ``sensordata`` of every named sensor."""
    out = {}
    for i in range(model.nsensor):
        a, n = int(model.sensor_adr[i]), int(model.sensor_dim[i])
        out[model.sensor(i).name] = slice(a, a + n)
    return out


def model_info(model: mujoco.MjModel) -> ModelInfo:
    """Default pose, gains and limits of a model from :func:`build_model`."""
    key = model.key(DEFAULT_KEY).id
    joints = [model.joint(i) for i in range(model.njnt) if model.jnt_type[i] == 3]
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, key)
    mujoco.mj_kinematics(model, data)
    sole_z = min(data.site(f"{side}_sole").xpos[2] for side in ("left", "right"))
    return ModelInfo(
        standing_height=float(data.qpos[2] - sole_z),
        default_qpos=model.key_qpos[key].copy(),
        kp=model.actuator_gainprm[:, 0].copy(),
        kd=-model.actuator_biasprm[:, 2].copy(),
        joint_range=model.jnt_range[[j.id for j in joints]].copy(),
        torque_limit=model.jnt_actfrcrange[[j.id for j in joints], 1].copy(),
        joint_names=tuple(j.name for j in joints),
    )
