"""Typed configuration of the environment, networks and PPO; variants as factory functions.

Everything is a dataclass with a docstring per field. Dicts appear only at the rsl-rl
boundary (:func:`rsl_rl_train_cfg`). The paper's three ablation variants:

* :func:`ours` -- terrain-consistent references, MLP actor ``[1024, 512, 256, 128]``;
* :func:`unmod_ref` -- flat (unmodified) references, MLP actor;
* :func:`ours_attn` -- terrain-consistent references, the cross-attention actor of Table II.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from torchref.clf import CLFConfig, scaled_clf_config
from torchref.consistency import ConsistencyConfig, foot_consistency
from torchref.exceptions import ConfigError
from torchref.feedforward import FeedforwardConfig
from torchref.reference import ReferenceConfig
from torchref.robots import g1
from training.curriculum import PROMOTION_METRICS
from training.function_refs import function_data, resolve_function
from training.terms import ObsTerm, RewardTerm

ACTUATED_SETS: dict[str, tuple[str, ...]] = {
    "legs": (*g1.LEG_JOINTS[0], *g1.LEG_JOINTS[1]),
    "legs_waist": (*g1.LEG_JOINTS[0], *g1.LEG_JOINTS[1], *g1.WAIST_JOINTS),
    "all": g1.JOINT_NAMES,
}
"""Joint names the policy drives, per ``EnvConfig.actuated_joints`` (MuJoCo hinge order)."""


def built_in_terms(name: str) -> tuple:
    """A built-in term list by its name in :mod:`training` (``"obs_terms:default_policy_terms"``).

    The config holds the default lists by name, as a checkpoint holds terms
    (:mod:`training.function_refs`), so this module does not import the term modules whose
    functions read its types.
    """
    return resolve_function(f"training.{name}")()


@dataclass
class SimConfig:
    """Physics."""

    backend: str = "rollout"
    """``"rollout"`` (C MuJoCo, CPU) or ``"warp"`` (MuJoCo Warp, GPU or warp's CPU device)."""
    physics_dt: float = 0.005
    """Physics step in seconds (200 Hz)."""
    decimation: int = 4
    """Physics steps per control step (0.02 s control period: 50 Hz)."""
    nthread: int | None = None
    """Rollout threads (None: ``os.cpu_count()``)."""
    num_model_variants: int = 8
    """Randomised model copies in the pool envs draw from at reset (1 disables model DR)."""
    warp_device: str | None = None
    """Warp device (None: CUDA when available)."""
    warp_nconmax: int | None = 64
    """Warp contacts allocated per world."""
    warp_njmax: int | None = 256
    """Warp constraint rows allocated per world."""
    contacts: str = "full"
    """``"full"``: every contact pair of ``scene_mjx.xml`` (49); ``"feet_only"``: feet-ground,
    feet-feet/shin and hand-thigh pairs (CPU training; falls are caught by the terminations);
    ``"feet_shins"``: those and the shin-ground pairs (terrain: a shin meets a stair edge)."""
    iterations: int | None = None
    """Constraint solver iterations (None: the scene's 5; CPU training uses 3)."""
    ls_iterations: int | None = None
    """Solver line-search iterations (None: the scene's 8; CPU training uses 5)."""

    def __post_init__(self) -> None:
        if self.contacts not in ("full", "feet_only", "feet_shins"):
            raise ConfigError(
                f"sim.contacts must be 'full', 'feet_only' or 'feet_shins', got {self.contacts!r}"
            )
        for name in ("iterations", "ls_iterations"):
            v = getattr(self, name)
            if v is not None and v < 1:
                raise ConfigError(f"sim.{name} must be >= 1 or None, got {v}")


@dataclass
class TerrainSetup:
    """Which terrain the envs walk on."""

    kind: str = "curriculum"
    """``"flat"`` (the scene's plane), ``"curriculum"`` (all types x levels) or one
    :class:`~torchref.terrain.generator.TerrainType` name (``"stairs_up"``, ...)."""
    num_levels: int = 10
    """Difficulty levels (rows)."""
    columns: tuple[str, ...] | None = None
    """With ``kind="curriculum"``: the type of each column (TerrainType names) instead of the
    default 20-column mix; env ``i`` starts in column ``i % len(columns)``."""
    max_init_level: int = 3
    """Envs start uniformly on levels ``0..max_init_level``."""
    size_m: float = 8.0
    """Sub-terrain side in metres."""
    border_m: float = 2.0
    """Flat border around the grid in metres."""
    platform_m: float = 3.0
    """Side of the flat central platform of stairs, slopes and stones (spawn area), metres."""
    seed: int = 0
    """Terrain seed."""
    step_height_m: tuple[float, float] = (0.05, 0.23)
    """Stair riser height from the easiest to the hardest level (m; Isaac Lab's range)."""
    slope: tuple[float, float] = (0.0, 0.4)
    """Slope rise over run from the easiest to the hardest level."""
    rough_amplitude_m: tuple[float, float] = (0.02, 0.10)
    """Random-rough half range from the easiest to the hardest level (m)."""

    def generator_kwargs(self) -> dict:
        """The :class:`~torchref.terrain.generator.TerrainConfig` fields this setup sets."""
        return {
            "size_m": self.size_m, "border_m": self.border_m, "platform_m": self.platform_m,
            "step_height_m": self.step_height_m, "slope": self.slope,
            "rough_amplitude_m": self.rough_amplitude_m,
        }  # fmt: skip


@dataclass
class CommandConfig:
    """Commands (paper Sec. IV-C): sample-and-hold SE(2) velocities, PD to target positions."""

    resample_s: tuple[float, float] = (3.0, 8.0)
    """Hold time of a command, uniform in this range (s)."""
    standing_fraction: float = 0.1
    """Fraction of commands that are zero (standing)."""
    position_fraction: float = 0.3
    """Fraction of commands that are PD control to a sampled target position."""
    vx: tuple[float, float] = (-0.5, 1.0)
    """Forward velocity range (m/s)."""
    vy: tuple[float, float] = (-0.3, 0.3)
    """Lateral velocity range (m/s)."""
    wz: tuple[float, float] = (-0.8, 0.8)
    """Yaw rate range (rad/s)."""
    target_distance_m: tuple[float, float] = (1.0, 3.5)
    """Distance of sampled target positions from the robot (m)."""
    position_kp: float = 0.8
    """Gain (1/s) of the PD position command: v = kp * error, clipped to the ranges."""
    heading_kp: float = 1.0
    """Gain (1/s) on the bearing to the target for the yaw-rate command."""
    heading_fraction: float = 0.0
    """Fraction of commands that hold a sampled world heading (legged_gym's heading command):
    ``v_x, v_y`` as the velocity commands, ``omega_z = clip(heading_command_kp wrap(heading -
    yaw))`` recomputed every step, so a robot turned away is asked to turn back."""
    heading_command_kp: float = 0.5
    """Gain (1/s) of the heading command's yaw rate (legged_gym's 0.5, as the evaluation's
    ``--heading-gain``)."""

    def __post_init__(self) -> None:
        fractions = (self.standing_fraction, self.position_fraction, self.heading_fraction)
        if min(fractions) < 0.0 or sum(fractions) > 1.0 + 1e-9:
            raise ConfigError(
                "commands: standing, position and heading fractions must be >= 0 and sum to "
                f"<= 1, got {fractions}"
            )


@dataclass
class ObservationConfig:
    """Observation scaling, noise and the depth camera."""

    ang_vel_scale: float = 0.25
    """Scale of the base angular velocity."""
    joint_vel_scale: float = 0.05
    """Scale of the joint velocities."""
    noise: bool = True
    """Add noise to the actor's observations."""
    ang_vel_noise: float = 0.2
    """Uniform noise half range on the angular velocity (rad/s, before scaling)."""
    gravity_noise: float = 0.05
    """Uniform noise half range on the projected gravity."""
    joint_pos_noise: float = 0.01
    """Uniform noise half range on the joint positions (rad)."""
    joint_vel_noise: float = 1.5
    """Uniform noise half range on the joint velocities (rad/s, before scaling)."""
    depth: bool = True
    """Render the 26x30 depth image (False: the depth group is absent, for benchmarks)."""
    depth_every: int = 1
    """Render every k-th control step (1: 50 Hz; 2 approximates a real 30-35 Hz camera)."""
    height_scan_size: tuple[int, int] = (11, 11)
    """Ground-truth height scan grid (x, y) around the base for the critic."""
    height_scan_spacing: float = 0.1
    """Height scan spacing in metres."""
    policy_terms: tuple[ObsTerm, ...] = field(
        default_factory=lambda: built_in_terms("obs_terms:default_policy_terms")
    )
    """The actor's observation terms in order (:mod:`training.obs_terms`): the ``policy``
    vector, its layout in the ONNX sidecar and its mirror all follow this list."""
    critic_terms: tuple[ObsTerm, ...] = field(
        default_factory=lambda: built_in_terms("obs_terms:default_critic_terms")
    )
    """The critic's privileged terms, after the noise-free actor terms."""


@dataclass
class RewardConfig:
    """Reward weights (per second; multiplied by the control period) and CLF parameters."""

    clf: CLFConfig = field(default_factory=CLFConfig)
    """The three CLF objectives (pelvis, swing foot, joints): CARE weights, sigma_1, sigma_2,
    alpha and the reward weights w_1, w_2 (paper Sec. IV-A); ``dt`` is set to the control
    period by the env."""
    clf_scale: float = 1.0
    """Multiplier of every CLF reward (r = w_1 r_V + w_2 r_Vdot per objective)."""
    action_rate: float = -0.01
    """Weight of ||a_t - a_{t-1}||^2."""
    torques: float = -1e-5
    """Weight of ||tau||^2 (PD torques)."""
    joint_limits: float = -5.0
    """Weight of the joint-limit violation (rad beyond 95 % of the range)."""
    self_collision: float = -1.0
    """Weight of the number of self contacts."""
    termination: float = -10.0
    """One-off penalty at a fall (not at timeouts)."""
    stance_pos: float = 0.0
    """Weight of ``exp(-||p_stance - p_landed||^2 / stance_pos_sigma_m^2)``: the stance sole
    stays where it landed (the measured sole at the last stance switch)."""
    stance_pos_sigma_m: float = 0.05
    """Length scale of the stance-position kernel (m)."""
    stance_vel: float = 0.0
    """Weight of ``exp(-||v_stance||^2 / stance_vel_sigma^2)``: the stance sole does not slip."""
    stance_vel_sigma: float = 0.2
    """Velocity scale of the no-slip kernel (m/s)."""
    track_lin_vel: float = 0.0
    """Weight of ``exp(-||v_xy,yaw frame - cmd_xy||^2 / track_sigma^2)`` (0: the CLF pelvis
    objective alone tracks the command, as in the paper)."""
    track_lin_vel_frame: str = "yaw"
    """The frame the velocity kernel reads ``v_xy`` in: ``"yaw"`` (the pelvis yaw, legged_gym's)
    or ``"heading"`` (the heading target ``heading_w``): a robot that turns away from where it
    was sent and walks on at the commanded speed is paid in the yaw frame, not in this one."""
    track_yaw_rate: float = 0.0
    """Weight of ``exp(-(omega_z - cmd_wz)^2 / track_yaw_sigma^2)``."""
    track_sigma: float = 0.5
    """Scale of the linear-velocity kernel (m/s)."""
    track_heading: float = 0.0
    """Weight of ``exp(-wrap(yaw - heading_w)^2 / track_heading_sigma^2)``, ``heading_w`` the
    yaw-rate command integrated from the start heading (a drift-free turning signal)."""
    track_heading_sigma: float = 0.25
    """Scale of the heading kernel (rad)."""
    heading_lag_rad: float = 0.5
    """The heading target is kept within this of the measured yaw, so an old disturbance is
    not paid for forever (rad)."""
    track_yaw_sigma: float = 0.5
    """Scale of the yaw-rate kernel (rad/s): the instantaneous pelvis yaw rate of a stepping
    robot swings by about 1 rad/s within a step, so a kernel much sharper than that pays
    nothing and gives no gradient."""
    swing_pos: float = 0.0
    """Weight of ``exp(-||p_swing - p_swing^ref||^2 / swing_pos_sigma_m^2)``: the swing sole
    follows the reference's swing path (on terrain: the swing hull over the next edge), a dense
    signal where the swing-foot CLF's r_V, scaled by its stiffest direction, is ~0."""
    swing_pos_sigma_m: float = 0.1
    """Length scale of the swing-position kernel (m)."""
    swing_land: float = 0.0
    """Weight of the landing kernel: the swing-position kernel at ``swing_land_sigma_m`` from
    phase fraction ``swing_land_from`` on (:func:`training.rewards.landing_position`). A stairs
    tread leaves the G1's foot ~0.02 m of room; the swing kernel's 0.15 m pays 0.64 at 0.1 m."""
    swing_land_sigma_m: float = 0.05
    """Length scale of the landing kernel (m)."""
    swing_land_from: float = 0.7
    """Phase fraction of the step from which the landing kernel pays."""
    toe_stub: float = 0.0
    """Weight (negative: a penalty) of toes and heels stubbed into the terrain
    (:func:`training.rewards.toe_stub`, 0-4 per step): the trips at the first riser."""
    action_norm: float = 0.0
    """Weight (negative: a penalty) of ``||a||^2``: with the ``reference`` action offset the
    residual on the reference's leg IK, so a penalty keeps the joints near the feedforward
    (whose swing path clears the stair edges)."""
    toe_stub_tolerance_m: float = 0.01
    """Depth below the terrain that still counts as resting on it (m)."""
    toe_stub_depth_m: float = 0.05
    """Depth at which one point's stub term saturates at 1 (m)."""
    climb_height: float = 0.0
    """Reward per metre of terrain height the stance foot gains at a stance switch, on the
    tiles whose spawn platform is their lowest level (``stairs_down`` and ``slope_down``: walking
    out of them climbs; :func:`training.reward_terms.climb_height`). Signed, so an episode's sum
    is the height climbed: stepping up and back down a riser earns nothing."""
    descend_height: float = 0.0
    """Reward per metre of terrain height the stance foot loses at a stance switch, on the tiles
    whose spawn platform is their highest level (``stairs_up`` and ``slope_up``: walking off them
    descends; :func:`training.reward_terms.descend_height`): the mirror of ``climb_height``."""
    contact_schedule: float = 0.0
    """Weight of the gait's contact schedule: half for the stance sole touching the ground,
    half for the swing sole off it in the middle of the step (``swing_clear_window``)."""
    swing_clear_window: tuple[float, float] = (0.15, 0.85)
    """Phase fractions of the step between which the swing sole should be off the ground."""
    terms: tuple[RewardTerm, ...] = field(
        default_factory=lambda: built_in_terms("reward_terms:default_terms")
    )
    """The reward terms in summation order (:mod:`training.reward_terms`): names, weights (the
    fields above, by name) and functions; logs and episode sums follow this list."""

    def __post_init__(self) -> None:
        if self.track_lin_vel_frame not in ("yaw", "heading"):
            raise ConfigError(
                f"rewards.track_lin_vel_frame must be 'yaw' or 'heading', got "
                f"{self.track_lin_vel_frame!r}"
            )


@dataclass
class DomainRandConfig:
    """Domain randomisation (paper: gains, friction, mass distribution, pushes, offsets)."""

    enabled: bool = True
    """Master switch."""
    friction: tuple[float, float] = (0.3, 1.2)
    """Ground-contact friction coefficient range (set on the contact pairs)."""
    kp_scale: tuple[float, float] = (0.85, 1.15)
    """Actuator stiffness scale range."""
    kd_scale: tuple[float, float] = (0.85, 1.15)
    """Actuator damping scale range."""
    mass_scale: tuple[float, float] = (0.9, 1.1)
    """Link mass scale range."""
    torso_com_offset_m: float = 0.025
    """Torso CoM offset half range (m, per axis)."""
    push_interval_s: tuple[float, float] = (1.0, 3.0)
    """Time between pushes (s)."""
    push_velocity: float = 0.5
    """Push: base xy velocity change half range (m/s)."""
    joint_offset: float = 0.015
    """Encoder bias half range (rad), per env and joint, on the observed joint positions."""
    intrinsics_scale: tuple[float, float] = (0.98, 1.02)
    """Per-episode scale of the camera focal lengths and principal point."""


@dataclass
class CurriculumConfig:
    """Terrain-level curriculum (legged_gym / Isaac Lab / mjlab rule)."""

    enabled: bool = True
    """Move envs between levels at reset."""
    promote_fraction: float = 0.5
    """Level up when the robot walked farther than this fraction of a sub-terrain side."""
    demote_fraction: float = 0.5
    """Level down when it walked less than this fraction of the commanded distance."""
    promotion_metric: str = "euclidean"
    """Norm of the spawn displacement the promotion compares with ``promote_fraction`` of a
    tile (:func:`training.curriculum.promotion_distance`): ``"euclidean"`` (the public rule)
    or ``"chebyshev"`` (along the farther tile axis, so a diagonal walk that crossed 4 of a
    flight's 7 risers does not promote). Demotion stays Euclidean."""
    fall_demotes: bool = False
    """A fall demotes one level and never promotes (:func:`training.curriculum.update_levels`'s
    ``fell``). The public rule reads the distance alone, so an episode that walked half a tile
    and then fell promotes: probe 26's pit tiles rose to level 5.4 while 80 % of their
    episodes fell."""
    spawn_half_range_m: float = 0.5
    """Envs spawn uniformly in the square of this half side around their tile's centre (m);
    beyond the 1.7 m platform of a stairs tile they start on the flight itself."""
    spawn_clearance_m: float = 0.0
    """The spawn height is the highest terrain within this distance of the spawn point along
    x and y (m; 0: the height under it), so a start across a riser stands on the upper tread
    and drops onto the lower one instead of starting with a foot inside the step."""
    wide_spawn_fraction: float = 0.0
    """Fraction of resets (drawn per reset) that spawn in the square of half side
    ``wide_spawn_half_range_m`` instead, so some starts are on the flight itself while the
    rest start on the platform and walk onto it (or off it, down)."""
    wide_spawn_half_range_m: float = 3.0
    """Half side of the wide spawn square (m); 3.0 covers the central 6 x 6 m of an 8 m tile."""
    floor_fraction: float = 0.0
    """Fraction of the envs of every column (the same envs all run: the first rows of the
    env-by-column grid) whose level never falls below ``floor_level``, so the risers the
    evaluation asks for keep being trained on while the rest of the column demotes to where
    the policy succeeds (run 8's climbing columns never held levels 3-6)."""
    floor_level: int = 3
    """Lowest level of the floored envs (with ``cpu_terrain``'s risers 0.04 + 0.02 * level m:
    3 is 0.10 m)."""
    aligned_start_fraction: float = 0.0
    """Fraction of resets (drawn per reset) that start as the sim-to-sim runner's episodes do
    (:mod:`torchref.deploy.terrain_eval`): standing, in the narrow spawn square on the tile's
    platform, facing one of the tile's four axes (a pyramid tile's flights run along them)
    within ``aligned_yaw_noise_rad``, with a heading command on that axis at a forward speed in
    ``aligned_vx`` held for the whole episode. The curriculum then promotes these envs on the
    walk the runner measures, across a flight from its foot or top with the heading held,
    instead of on any walk from anywhere (probe 19: levels 4 both ways, most runner flights
    failed)."""
    aligned_vx: tuple[float, float] = (0.3, 0.6)
    """Forward speed range of an aligned start's command (m/s; the runner's 0.3-0.6)."""
    aligned_yaw_noise_rad: float = 0.1
    """Half range of an aligned start's yaw about its axis (rad; the runner's 0.1)."""

    def __post_init__(self) -> None:
        if not (self.spawn_half_range_m > 0 and self.spawn_clearance_m >= 0):
            raise ConfigError(
                "spawn_half_range_m must be > 0 and spawn_clearance_m >= 0, got "
                f"{self.spawn_half_range_m}, {self.spawn_clearance_m}"
            )
        if not (0.0 <= self.wide_spawn_fraction <= 1.0 and self.wide_spawn_half_range_m > 0):
            raise ConfigError(
                "wide_spawn_fraction must be in [0, 1] and wide_spawn_half_range_m > 0, got "
                f"{self.wide_spawn_fraction}, {self.wide_spawn_half_range_m}"
            )
        if not (0.0 <= self.floor_fraction <= 1.0 and self.floor_level >= 0):
            raise ConfigError(
                "floor_fraction must be in [0, 1] and floor_level >= 0, got "
                f"{self.floor_fraction}, {self.floor_level}"
            )
        lo, hi = self.aligned_vx
        if not (0.0 <= self.aligned_start_fraction <= 1.0 and 0.0 <= lo <= hi):
            raise ConfigError(
                "aligned_start_fraction must be in [0, 1] and aligned_vx an ordered range of "
                f"speeds >= 0, got {self.aligned_start_fraction}, {self.aligned_vx}"
            )
        if self.promotion_metric not in PROMOTION_METRICS:
            raise ConfigError(
                f"promotion_metric must be one of {PROMOTION_METRICS}, got "
                f"{self.promotion_metric!r}"
            )
        if not 0.0 <= self.aligned_yaw_noise_rad < math.pi / 4:
            raise ConfigError(
                "aligned_yaw_noise_rad must be in [0, pi/4) (an axis, not a diagonal), got "
                f"{self.aligned_yaw_noise_rad}"
            )


@dataclass
class EnvConfig:
    """The G1 environment."""

    num_envs: int = 4096
    """Parallel environments."""
    device: str = "cpu"
    """Torch device of observations, rewards and the renderer."""
    episode_s: float = 20.0
    """Episode length in seconds (timeout)."""
    action_scale: float | tuple[float, ...] = 0.25
    """Joint target = default + action_scale * action (rad): one value, or one per actuated
    joint (in ``torchref.robots.g1.JOINT_NAMES`` order of the actuated set)."""
    actuated_joints: str = "all"
    """Joints the policy drives: ``"legs"`` (12), ``"legs_waist"`` (15: legs and the three
    waist joints) or ``"all"`` (29). The others are PD-held at their reference: the shoulder
    pitch joints follow the reference's arm sinusoids, every other held joint its default (the
    waist and arms at zero), so the joint CLF objective still measures tracking."""
    action_offset: str = "default"
    """What an action of zero means for the driven joints: ``"default"`` (the nominal pose:
    target = default + scale * a) or ``"reference"`` (the reference's leg IK,
    :func:`torchref.feedforward.reference_leg_joints`: target = q_ff(t) + scale * a, so the
    policy learns corrections to a stepping gait; the policy then also observes q_ff)."""
    feedforward: FeedforwardConfig = field(default_factory=FeedforwardConfig)
    """Leg IK settings of the ``"reference"`` action offset."""
    standing_start_fraction: float = 0.0
    """Fraction of resets that start from the nominal standing pose at phase 0 (the rest start
    on the reference from the IK bank when ``init_on_reference``): a deployed policy starts
    standing."""
    action_clip: float = 10.0
    """Actions are clipped to +/- this before scaling."""
    consistent_reference: bool = True
    """Terrain-consistent references (ours) or the flat reference (unMod-Ref)."""
    consistency: ConsistencyConfig = field(default_factory=ConsistencyConfig)
    """Sizes of the terrain-consistent reference (its ``modify`` follows
    ``consistent_reference``); the footholds the env builds are shrunk by its
    ``foothold_margin_m``."""
    policy_reference: str = "reward"
    """The reference the leg-IK action offset and the observations read: ``"reward"`` (the
    one the rewards track, terrain-consistent where ``consistent_reference``) or ``"flat"``
    (the flat LIP reference whatever the rewards track: Table III's third arm, which separates
    the reward's effect from the feedforward's)."""
    init_on_reference: bool = True
    """Start episodes on the reference: IK of the reference at a random phase (from a bank of
    IK solutions computed once at construction and moved rigidly to each spawn pose)."""
    reference_bank_size: int = 32
    """IK solutions in the start-state bank (random phase, stance side and command each)."""
    fall_height_m: float = 0.35
    """Fall: pelvis lower than this above the terrain under it."""
    max_tilt_rad: float = 1.0
    """Excessive tilt: angle between the base z axis and the world z axis."""
    seed: int = 0
    """Seed of the env's random streams."""
    compile: bool = False
    """Run the per-step tensor program (outputs, gait, commands, reference, FK, CLF rewards,
    terminations, observations) as ``torch.compile`` graphs: ~4x less env overhead at 64 CPU
    envs, at the price of a one-off compile (about a minute on 2 cores, cached on disk after).
    The training CLIs turn it on; tests and notebooks leave it off (same code, eager)."""
    sim: SimConfig = field(default_factory=SimConfig)
    """Physics."""
    terrain: TerrainSetup = field(default_factory=TerrainSetup)
    """Terrain."""
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    """Gait / LIP reference parameters; the env replaces its ``cmd_min`` / ``cmd_max`` by the
    command ranges of ``commands`` (:func:`env_reference`)."""
    commands: CommandConfig = field(default_factory=CommandConfig)
    """Commands."""
    observations: ObservationConfig = field(default_factory=ObservationConfig)
    """Observations."""
    rewards: RewardConfig = field(default_factory=RewardConfig)
    """Rewards."""
    randomization: DomainRandConfig = field(default_factory=DomainRandConfig)
    """Domain randomisation."""
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)
    """Curriculum."""

    @property
    def control_dt(self) -> float:
        """Control period in seconds."""
        return self.sim.physics_dt * self.sim.decimation

    @property
    def max_episode_length(self) -> int:
        """Episode length in control steps."""
        return int(round(self.episode_s / self.control_dt))

    def __post_init__(self) -> None:
        if self.num_envs < 1:
            raise ConfigError(f"num_envs must be >= 1, got {self.num_envs}")
        if self.sim.backend not in ("rollout", "warp"):
            raise ConfigError(f"sim.backend must be 'rollout' or 'warp', got {self.sim.backend!r}")
        if self.observations.depth_every < 1:
            raise ConfigError("observations.depth_every must be >= 1")
        if self.actuated_joints not in ACTUATED_SETS:
            raise ConfigError(
                f"actuated_joints must be one of {sorted(ACTUATED_SETS)}, got "
                f"{self.actuated_joints!r}"
            )
        scale = self.action_scale
        n = len(ACTUATED_SETS[self.actuated_joints])
        if isinstance(scale, tuple) and len(scale) != n:
            raise ConfigError(f"action_scale needs 1 or {n} values, got {len(scale)}")
        if not all(v > 0 for v in (scale if isinstance(scale, tuple) else (scale,))):
            raise ConfigError(f"action_scale must be > 0, got {scale}")
        if self.action_offset not in ("default", "reference"):
            raise ConfigError(
                f"action_offset must be 'default' or 'reference', got {self.action_offset!r}"
            )
        if not 0.0 <= self.standing_start_fraction <= 1.0:
            raise ConfigError("standing_start_fraction must lie in [0, 1]")
        if self.policy_reference not in ("reward", "flat"):
            raise ConfigError(
                f"policy_reference must be 'reward' or 'flat', got {self.policy_reference!r}"
            )


@dataclass
class PolicyConfig:
    """Actor and critic networks."""

    actor: str = "mlp"
    """``"mlp"`` (DepthMLPModel) or ``"attention"`` (CrossAttentionModel, Table II)."""
    actor_hidden: tuple[int, ...] = (1024, 512, 256, 128)
    """MLP actor hidden sizes (paper); for the attention actor, the head after the fusion."""
    attention_head: tuple[int, ...] = (256, 128)
    """Cross-attention actor head hidden sizes (Table II: 128 -> 256 -> 128 -> n_a)."""
    conv_channels: tuple[int, ...] = (32, 64)
    """Cross-attention CNN channels (Table II)."""
    embed_dim: int = 64
    """Cross-attention width d (Table II)."""
    num_heads: int = 4
    """Cross-attention heads h (Table II)."""
    critic_hidden: tuple[int, ...] = (512, 256, 128)
    """Critic MLP hidden sizes."""
    activation: str = "elu"
    """Activation (rsl-rl name)."""
    init_std: float = 1.0
    """Initial action standard deviation (in action units, times ``action_scale`` in rad)."""
    max_std: float | None = None
    """Upper clamp on the action standard deviation (action units), or None for none. The
    entropy bonus grows the std of joints whose noise the clip and the PD hide: without a cap
    the terrain runs' ankle-roll std reached 10 (2.5 rad of noise, beyond the joint's range).
    Clamped in the forward pass (rsl-rl's ``std_range``) and the parameter projected under it
    after every optimiser step (:func:`training.train.project_std_after_steps`): a clamp alone
    gives a parameter above the cap no gradient, so run 10's clamped joints explored at exactly
    the cap for the whole run."""
    obs_normalization: bool = True
    """Running observation normalisation in actor and critic."""

    def __post_init__(self) -> None:
        if self.init_std <= 0.0:
            raise ConfigError(f"init_std must be > 0, got {self.init_std}")
        if self.max_std is not None and not self.max_std >= self.init_std:
            raise ConfigError(
                f"max_std must be None or >= init_std ({self.init_std}), got {self.max_std}"
            )


@dataclass
class PPOConfig:
    """rsl-rl PPO settings."""

    num_steps_per_env: int = 24
    """Rollout length per iteration."""
    learning_rate: float = 1e-3
    """Initial learning rate (adaptive schedule)."""
    num_learning_epochs: int = 5
    """Epochs per update."""
    num_mini_batches: int = 4
    """Mini-batches per epoch."""
    clip_param: float = 0.2
    """PPO clip."""
    gamma: float = 0.99
    """Discount."""
    lam: float = 0.95
    """GAE lambda."""
    entropy_coef: float = 0.005
    """Entropy bonus."""
    value_loss_coef: float = 1.0
    """Value loss weight."""
    desired_kl: float = 0.01
    """Target KL of the adaptive schedule."""
    max_grad_norm: float = 1.0
    """Gradient clipping."""
    save_interval: int = 50
    """Iterations between checkpoints."""
    symmetry: bool = False
    """Left/right mirror augmentation of every PPO batch (rsl-rl ``symmetry_cfg``, the G1
    mirror of :mod:`training.symmetry`)."""
    mirror_loss_coeff: float = 0.0
    """With ``symmetry``: weight of rsl-rl's mirror loss, the MSE between the action mean at a
    mirrored observation and the mirrored action mean. Augmentation alone cannot repair a
    policy that is already one-sided: the mirrored samples reuse the originals' old log
    probabilities, so their PPO ratio is ~0 and so is their gradient; the mirror loss is a
    direct regression."""


@dataclass
class TrainConfig:
    """A training run: variant name, env, networks, PPO."""

    variant: str = "ours"
    """Variant name (``ours``, ``unmod_ref``, ``ours_attn``)."""
    env: EnvConfig = field(default_factory=EnvConfig)
    """Environment."""
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    """Networks."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """PPO."""
    max_iterations: int = 30000
    """PPO iterations (paper: 30k)."""
    seed: int = 0
    """Torch seed."""


def ours() -> TrainConfig:
    """Terrain-consistent references, MLP actor (the paper's main policy)."""
    return TrainConfig(variant="ours")


def unmod_ref() -> TrainConfig:
    """Ablation: flat (unmodified) LIP references, MLP actor."""
    cfg = TrainConfig(variant="unmod_ref")
    cfg.env.consistent_reference = False
    return cfg


def ours_attn() -> TrainConfig:
    """Terrain-consistent references, cross-attention actor (paper Table II)."""
    cfg = TrainConfig(variant="ours_attn")
    cfg.policy.actor = "attention"
    return cfg


def cpu_walk() -> TrainConfig:
    """A flat-ground walking recipe a 2-core CPU can train (docs/training.md, "CPU recipe").

    Flat plane, no depth image, the 12 leg joints driven (waist and arms PD-held on their
    reference), feet-only contacts with 3 / 5 solver iterations, CLF rewards scaled by each
    Lyapunov function's own size (:func:`torchref.clf.scaled_clf_config`), dense stance-foot
    terms and velocity-tracking kernels, no fall penalty (positive rewards make living longer
    pay) and early termination of hopeless episodes, smaller networks, milder pushes, half the
    starts standing; actions are residuals on the reference's leg IK, the turning signal is
    the integrated heading, and PPO mirrors its batches with rsl-rl's mirror loss.

    Every field is set once, to its final value; the comments say which stage of the shipped
    run (docs/training.md, "The second long run") found it. The short runs that compare these
    settings one at a time are the named changes of :mod:`training.experiments`.
    """
    cfg = TrainConfig(variant="cpu_walk", max_iterations=3000)
    e = cfg.env
    e.num_envs = 256
    e.consistent_reference = False
    e.terrain.kind = "flat"
    e.observations.depth = False
    e.actuated_joints = "legs"
    e.standing_start_fraction = 0.5
    e.fall_height_m = 0.5
    e.max_tilt_rad = 0.8
    e.sim.contacts = "feet_only"
    e.sim.iterations, e.sim.ls_iterations = 3, 5
    e.commands.position_fraction = 0.0
    e.commands.vx, e.commands.vy, e.commands.wz = (-0.4, 0.8), (-0.3, 0.3), (-0.6, 0.6)
    e.randomization.push_velocity = 0.3
    e.randomization.push_interval_s = (3.0, 6.0)
    # The policy shuffled after four stages of rewards from the default pose: as residuals on
    # the reference's leg IK a zero action steps (the feet rise 5-6 cm at once), and the policy
    # learns the corrections that balance it (docs/training.md, "Feedforward").
    e.action_offset = "reference"
    r = e.rewards
    r.clf = scaled_clf_config()
    # The self-scaled swing-foot r_V paid 0.85 for a foot left on the ground (10 cm below its
    # apex) and the policy stood still; eta_max 0.1 pays 0.37 there.
    r.clf.swing_foot.eta_max = 0.1
    r.termination = 0.0
    r.joint_limits = -1.0
    r.stance_pos, r.stance_vel = 2.0, 2.0
    # Lifting the sole in mid-swing has to pay (it never left the ground at 0 and 2.0), but
    # beside the velocity kernels, not above them: at 6.0 the policy walked backwards and
    # turned one way whatever the command.
    r.contact_schedule = 3.0
    # Sigma 0.5: the instantaneous errors carry the LIP sway and the stepping yaw wobble
    # (0.5 m/s, 1.3 rad/s), where sigma-0.25 kernels pay exp(-4) and exp(-27), no signal.
    r.track_lin_vel, r.track_sigma = 5.0, 0.5
    r.track_yaw_rate, r.track_yaw_sigma = 1.0, 0.5
    # The stepping wobble hides a steady spin from the yaw-rate kernel; the integrated heading
    # sees it (the policy spun at 0.8 rad/s at every command without it).
    r.track_heading, r.track_heading_sigma = 4.0, 0.25
    p = cfg.policy
    p.actor_hidden, p.critic_hidden = (256, 128, 64), (256, 128, 64)
    p.init_std = 0.5
    # 256 x 24 = 6,144 samples per iteration in 2 mini-batches: the update's fixed Python cost
    # per gradient step is amortised (4 x 5 small steps took 40 % of each CPU iteration).
    cfg.ppo.num_learning_epochs, cfg.ppo.num_mini_batches = 4, 2
    # Mirror augmentation alone left a policy that spun at 0.6 rad/s at every command: the
    # mirrored samples carry no gradient (PPOConfig.mirror_loss_coeff); the mirror loss does.
    cfg.ppo.symmetry, cfg.ppo.mirror_loss_coeff = True, 1.0
    return cfg


TERRAIN_COLUMNS = (
    "stairs_down", "stairs_up", "rough", "slope_up", "stairs_down", "stairs_up", "slope_down",
    "flat",
)  # fmt: skip
"""Column types of the ``cpu_terrain`` curriculum: half stairs (a ``stairs_down`` tile's
platform is its lowest level, so walking out of it climbs; ``stairs_up`` descends), a quarter
slopes, rough and flat ground."""


def cpu_terrain() -> TrainConfig:
    """The stairs recipe on a 2-core CPU (docs/training.md, "The terrain recipe").

    :func:`cpu_walk` on the terrain curriculum (8 levels x 8 columns of 8 m tiles, half of
    them stairs with risers 0.04-0.18 m and 0.3 m treads, slopes up to 0.35 rise over run,
    rough ground up to +-0.08 m), the terrain-consistent reference (Ours) in the reward, the
    leg-IK action offset and the observation, and a 17 x 11 height scan for the actor
    (:func:`training.obs_terms.terrain_policy_terms`). Shin-ground contacts are on, so a shin
    meets a stair edge as in the full scene. Start it from the flat policy
    (``torchref-train --variant cpu_terrain --init-from policies/g1_flat_walk/model.pt``): the
    new input weights start at zero, so iteration 0 walks as the flat policy does.
    """
    cfg = cpu_walk()
    cfg.variant = "cpu_terrain"
    e = cfg.env
    e.consistent_reference = True
    t = e.terrain
    t.kind, t.columns, t.num_levels, t.max_init_level = "curriculum", TERRAIN_COLUMNS, 8, 1
    t.step_height_m, t.slope, t.rough_amplitude_m = (0.04, 0.18), (0.0, 0.35), (0.02, 0.08)
    e.sim.contacts = "feet_shins"
    e.observations.policy_terms = built_in_terms("obs_terms:terrain_policy_terms")
    # Stairs are climbed forward. The second run (docs/training.md) walked backwards on 30 % of
    # its commands and turned along the flights; its curriculum stalled at 0.04-0.06 m risers.
    e.commands.vx, e.commands.vy, e.commands.wz = (0.0, 0.7), (-0.15, 0.15), (-0.4, 0.4)
    # The second run lifted its soles 0.3-0.4 m (the reference's apex is 0.10 m) and still hit
    # the risers: the swing-foot CLF's r_V paid ~0 all run (V 50-90 against its sigma_1^2 of
    # 0.38). A kernel on the swing path pays at 0.1-0.2 m errors, where the run was.
    e.rewards.swing_pos, e.rewards.swing_pos_sigma_m = 4.0, 0.15
    # The third run (swing kernel, iteration 500) climbed no flight: a sole placed 0.05 m past
    # an edge leaves the heel over it, and a path that clears the edge with the sole drives
    # the toe into the riser (0.41 edge contacts per step). The G1's foot in the reference.
    e.consistency = foot_consistency()
    # Run 5 learnt to stop in front of terrain (the reference follows the feet, so stepping in
    # place lost only the velocity kernel); tripled, the same start climbed every lagging
    # column of the curriculum (run 6, docs/training.md).
    e.rewards.track_lin_vel = 15.0
    return cfg


def cpu_terrain_unmod() -> TrainConfig:
    """Table III's unMod-Ref arm of :func:`cpu_terrain`: the flat reference in the reward, the
    leg-IK action offset and the observation; everything else (start, seed, budget, commands,
    randomisation, networks, height scan) the same."""
    cfg = cpu_terrain()
    cfg.variant = "cpu_terrain_unmod"
    cfg.env.consistent_reference = False
    return cfg


def cpu_terrain_reward_only() -> TrainConfig:
    """Table III's third arm of :func:`cpu_terrain`: the terrain-consistent reference in the
    reward only (the paper's Ours, whose actions carry no reference offset), the flat one in
    the leg-IK action offset and the observation."""
    cfg = cpu_terrain()
    cfg.variant = "cpu_terrain_reward_only"
    cfg.env.policy_reference = "flat"
    return cfg


VARIANTS = {
    "ours": ours, "unmod_ref": unmod_ref, "ours_attn": ours_attn, "cpu_walk": cpu_walk,
    "cpu_terrain": cpu_terrain, "cpu_terrain_unmod": cpu_terrain_unmod,
    "cpu_terrain_reward_only": cpu_terrain_reward_only,
}  # fmt: skip
"""Variant factories by name."""


def variant(name: str) -> TrainConfig:
    """The factory of a variant by name."""
    if name not in VARIANTS:
        raise ConfigError(f"unknown variant {name!r}; choose from {sorted(VARIANTS)}")
    return VARIANTS[name]()


ACTOR_GROUPS = ["policy", "depth"]
"""Observation groups of the actor (1-D proprioception + command + phase, depth image)."""
CRITIC_GROUPS = ["critic", "depth_clean"]
"""Observation groups of the critic (privileged 1-D, noise-free depth image)."""


def rsl_rl_train_cfg(cfg: TrainConfig, depth: bool = True) -> dict:
    """The rsl-rl ``train_cfg`` dict of a run (the only place configs become dicts)."""
    p, o = cfg.policy, cfg.ppo
    dist = {"class_name": "GaussianDistribution", "init_std": p.init_std, "std_type": "scalar"}
    if p.max_std is not None:
        dist["std_range"] = (1e-6, p.max_std)
    if p.actor == "mlp":
        actor = {
            "class_name": "training.networks:DepthMLPModel",
            "hidden_dims": list(p.actor_hidden),
        }
    elif p.actor == "attention":
        actor = {
            "class_name": "training.networks:CrossAttentionModel",
            "hidden_dims": list(p.attention_head),
            "conv_channels": list(p.conv_channels),
            "embed_dim": p.embed_dim,
            "num_heads": p.num_heads,
        }
    else:
        raise ConfigError(f"policy.actor must be 'mlp' or 'attention', got {p.actor!r}")
    actor.update(activation=p.activation, obs_normalization=p.obs_normalization)
    actor["distribution_cfg"] = dist
    critic = {
        "class_name": "training.networks:DepthMLPModel",
        "hidden_dims": list(p.critic_hidden),
        "activation": p.activation,
        "obs_normalization": p.obs_normalization,
    }
    groups = {
        "actor": ACTOR_GROUPS if depth else ACTOR_GROUPS[:1],
        "critic": CRITIC_GROUPS if depth else CRITIC_GROUPS[:1],
    }
    from training.symmetry import rsl_rl_symmetry_cfg  # deferred: config stays light to import

    return {
        "algorithm": {
            "class_name": "PPO",
            "symmetry_cfg": rsl_rl_symmetry_cfg(o.symmetry, o.mirror_loss_coeff),
            "num_learning_epochs": o.num_learning_epochs,
            "num_mini_batches": o.num_mini_batches,
            "clip_param": o.clip_param,
            "gamma": o.gamma,
            "lam": o.lam,
            "value_loss_coef": o.value_loss_coef,
            "entropy_coef": o.entropy_coef,
            "learning_rate": o.learning_rate,
            "max_grad_norm": o.max_grad_norm,
            "desired_kl": o.desired_kl,
            "schedule": "adaptive",
        },
        "actor": actor,
        "critic": critic,
        "obs_groups": groups,
        "num_steps_per_env": o.num_steps_per_env,
        "save_interval": o.save_interval,
        "logger": "tensorboard",
        "check_for_nan": True,
    }


def env_reference(e: EnvConfig) -> ReferenceConfig:
    """The reference configuration of an env: ``e.reference`` with the command limits set to the
    sampled ranges of ``e.commands``, so one pair of ranges says both what the policy is trained
    on and what its reference accepts (the env, its ONNX sidecar and the deployment loop)."""
    c = e.commands
    lo, hi = (c.vx[0], c.vy[0], c.wz[0]), (c.vx[1], c.vy[1], c.wz[1])
    return dataclasses.replace(e.reference, cmd_min=lo, cmd_max=hi)


def get_path(cfg, path: str):
    """The value of the dotted field ``path`` (``"env.rewards.track_sigma"``) of a config.

    Raises:
        ConfigError: A section or field of the path does not exist.
    """
    return _walk(cfg, path)[-1][0]


def set_path(cfg, path: str, value) -> None:
    """Set the dotted field ``path`` of a config to ``value``; a frozen section on the way (e.g.
    ``env.consistency``) is replaced by a copy with the field set, which runs its validation.

    Raises:
        ConfigError: A section or field of the path does not exist.
    """
    steps = _walk(cfg, path)
    _set_field([obj for obj, _ in steps[:-1]], [name for _, name in steps[1:]], value)


def _walk(cfg, path: str) -> list:
    """``[(cfg, None), (section, name), ..., (leaf value, leaf name)]`` along ``path``:
    each pair is an object and the name it has in the one before it."""
    names = path.strip().split(".")
    steps = [(cfg, None)]
    for i, name in enumerate(names):
        parent = steps[-1][0]
        if not dataclasses.is_dataclass(parent) or not hasattr(parent, name):
            what = "field" if i == len(names) - 1 else "config section"
            raise ConfigError(f"no {what} {name!r} in {path!r} ({type(parent).__name__})")
        steps.append((getattr(parent, name), name))
    return steps


def _set_field(chain: list, names: list[str], value) -> None:
    """Sets ``names[-1]`` on ``chain[-1]``, replacing frozen sections up the chain."""
    obj, leaf = chain[-1], names[-1]
    if dataclasses.is_dataclass(obj) and obj.__dataclass_params__.frozen:
        _set_field(chain[:-1], names[:-1], dataclasses.replace(obj, **{leaf: value}))
        return
    setattr(obj, leaf, value)
    if hasattr(obj, "__post_init__"):
        obj.__post_init__()


def to_dict(cfg) -> dict:
    """A plain nested dict of any config (for logging and checkpoints): only numbers, strings,
    booleans, None, tuples, lists and dicts, so a checkpoint holding it loads with
    ``torch.load(..., weights_only=True)``; a term's function is stored by its importable name
    (:func:`training.function_refs.function_ref`).

    Raises:
        ConfigError: A function without an importable name (a lambda, a local function) or a
            value that is not plain data.
    """
    return _plain(dataclasses.asdict(cfg), "cfg")


def _plain(x, where: str):
    if x is None or isinstance(x, bool | int | float | str):
        return x
    if isinstance(x, dict):
        return {k: _plain(v, f"{where}.{k}") for k, v in x.items()}
    if callable(x):  # before tuples: a parametrised term function may be a named tuple
        try:
            return function_data(x)
        except ConfigError as err:
            raise ConfigError(f"{where}: {err}") from err
    if isinstance(x, list | tuple):
        return tuple(_plain(v, f"{where}[{i}]") for i, v in enumerate(x))
    raise ConfigError(f"{where}: {type(x).__name__} is not plain data a checkpoint can store")
