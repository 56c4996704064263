"""Left/right mirror symmetry of the G1 for rsl-rl's symmetry augmentation.

The mirror is the reflection ``y -> -y`` of the world through the robot's sagittal (x-z) plane.
On the G1 it swaps every ``left_*`` joint with its ``right_*`` partner and negates every roll
and yaw angle (pitch, knee and elbow angles keep their sign; the waist maps to itself, yaw and
roll negated). ``tests/test_symmetry.py`` proves the rule on the MuJoCo model: mirrored joint
angles put every body at the mirror image of its partner's pose.

Pieces:

* :func:`joint_mirror` -- permutation and signs of a list of G1 hinges.
* :class:`LayoutMirror` -- the mirror of one flat observation vector described by a *layout*
  (a list of ``{"name", "size", "mirror"}`` dicts, see :data:`MIRROR_KINDS`), precomputed as one
  gather index and one sign vector.
* :class:`G1Symmetry` -- per-group layouts plus the action mirror; its :meth:`G1Symmetry.augment`
  has rsl-rl's ``data_augmentation_func`` contract.
* :func:`g1_data_augmentation` -- the module-level function rsl-rl calls; it uses
  ``env.symmetry``.
* :func:`rsl_rl_symmetry_cfg` -- the ``symmetry_cfg`` dict of the algorithm config.

Plugging it into rsl-rl-lib 5.5.1 (read from ``rsl_rl/extensions/symmetry.py`` and
``rsl_rl/algorithms/ppo.py``):

1. The env (the ``VecEnv`` given to ``OnPolicyRunner``) exposes ``env.symmetry``, a
   :class:`G1Symmetry` built from a layout for *every* observation group it returns (rsl-rl's
   storage keeps all groups, so the mini-batches carry all of them; a group without a layout
   raises :class:`~torchref.exceptions.ConfigError`) and the actuated joint names in action
   order. Image groups ``(B, C, H, W)`` are flattened per sample; give them a one-entry layout
   ``[{"name": "depth", "size": C * H * W, "mirror": "image:H,W"}]`` (a column flip, exact for a
   camera on the sagittal plane with a centred principal point: the chest camera sits at y = 0
   of ``torso_link`` and ``cx = 14.99`` for W = 30 is 0.01 px off the centre 15.0; per-episode
   intrinsics randomisation makes the flip approximate).
2. ``train_cfg["algorithm"]["symmetry_cfg"] = rsl_rl_symmetry_cfg(True, coeff)``, i.e.::

       {
           "use_data_augmentation": True,
           "use_mirror_loss": coeff > 0,
           "mirror_loss_coeff": coeff,
           "data_augmentation_func": "training.symmetry:g1_data_augmentation",
       }

   These are exactly the keyword arguments of ``rsl_rl.extensions.Symmetry.__init__`` except
   ``env``, which ``PPO.construct_algorithm`` (``resolve_symmetry_config``) inserts itself; a
   ``None`` ``symmetry_cfg`` disables the extension. ``data_augmentation_func`` is resolved by
   ``rsl_rl.utils.resolve_callable``: a callable, or a ``"module:attr"`` string (used here: it
   stays a plain string in logged configs, and ``resolve_class`` deep-copies the algorithm
   config, which would copy a bound method's object).
3. rsl-rl calls ``data_augmentation_func(env=env, obs=obs, actions=actions)`` with keywords
   only, where ``obs`` is the mini-batch ``TensorDict`` (batch ``[B]``) or None and ``actions``
   is ``(B, A)`` or None (the mirror loss mirrors the actor's mean actions with ``obs=None``). It
   must return ``(obs_aug, actions_aug)``: originals in the first ``B`` rows, mirrors in the
   next ``B`` (``num_aug = 2``), None where the input was None. Symmetry is refused for
   recurrent actors/critics.

Mirroring twice is the identity for every kind; :class:`LayoutMirror` checks this when built.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
from tensordict import TensorDict

from torchref.exceptions import ConfigError, ShapeError
from torchref.robots import g1

AUGMENTATION_FUNC = "training.symmetry:g1_data_augmentation"
"""``data_augmentation_func`` string for rsl-rl (resolved by ``rsl_rl.utils.resolve_callable``)."""

MIRROR_KINDS = (
    "polar", "axial", "joints", "command", "phase", "none", "negate", "swap", "scan:NX,NY",
    "image:H,W",
)  # fmt: skip
"""Mirror kinds of a layout entry:

* ``polar``: 3-vector in an x-forward, y-left, z-up frame (gravity, linear velocity,
  positions): ``(x, y, z) -> (x, -y, z)``.
* ``axial``: angular velocity (a pseudo-vector): ``(x, y, z) -> (-x, y, -z)``.
* ``joints``: :func:`joint_mirror` of the joint list (the entry's ``"joint_names"`` if given,
  else the list :class:`LayoutMirror` was built with); size = its length.
* ``command``: SE(2) command ``(v_x, v_y, w_z) -> (v_x, -v_y, -w_z)``.
* ``phase``: gait clock ``(sin a, cos a) -> (-sin a, -cos a)``: the clock turns half a turn per
  step, so swapping the stance side adds pi.
* ``none``: invariant (any size). ``negate``: ``-x`` (any size, e.g. a yaw error).
* ``swap``: left/right pair ``(l, r) -> (r, l)``.
* ``scan:NX,NY``: height scan flattened ``ix * NY + iy`` with y lateral and centred:
  ``iy -> NY - 1 - iy``.
* ``image:H,W``: image ``(C, H, W)`` flattened row-major, columns lateral: ``w -> W - 1 - w``
  (size ``C * H * W``).
"""

_FIXED = {
    "polar": ([0, 1, 2], [1.0, -1.0, 1.0]),
    "axial": ([0, 1, 2], [-1.0, 1.0, -1.0]),
    "command": ([0, 1, 2], [1.0, -1.0, -1.0]),
    "phase": ([0, 1], [-1.0, -1.0]),
    "swap": ([1, 0], [1.0, 1.0]),
}
"""Local permutation and signs of the fixed-size kinds."""


# --- joints -------------------------------------------------------------------------------


def mirror_name(name: str) -> str:
    """The mirror partner of a G1 joint or body name (``left_*`` <-> ``right_*``, else itself)."""
    if name.startswith("left_"):
        return "right_" + name[len("left_") :]
    if name.startswith("right_"):
        return "left_" + name[len("right_") :]
    return name


def joint_sign(name: str) -> float:
    """Sign of a G1 hinge angle under the mirror: -1 for roll and yaw joints, else +1.

    Every G1 hinge turns about its link's x (roll), y (pitch, knee, elbow) or z (yaw) axis, and
    the right links' frames are the mirror images of the left ones with the same axis
    directions (checked against MuJoCo in ``tests/test_symmetry.py``). A reflection y -> -y
    keeps rotations about y and negates rotations about x and z, hence the rule; no G1 joint
    needs an exception. The joint ranges agree: each right roll/yaw range is the negated left
    one (e.g. hip roll [-0.52, 2.97] vs [-2.97, 0.52]), so mirrored poses stay within limits.
    """
    return -1.0 if ("roll" in name or "yaw" in name) else 1.0


def joint_mirror(joint_names: Sequence[str]) -> tuple[list[int], list[float]]:
    """Permutation and signs mirroring a vector over G1 hinges.

    ``mirrored[..., i] = sign[i] * x[..., perm[i]]``.

    Args:
        joint_names: Distinct names from ``torchref.robots.g1.JOINT_NAMES``, in vector order
            (e.g. the 12 leg joints, or all 29). Every ``left_*`` joint needs its ``right_*``
            partner in the list and vice versa.

    Returns:
        ``(perm, sign)``, each of length ``len(joint_names)``.

    Raises:
        ConfigError: A name is unknown, repeated, or its mirror partner is missing.
    """
    names = list(joint_names)
    known = set(g1.JOINT_NAMES)
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ConfigError(f"unknown G1 joint names {unknown}; expected names of g1.JOINT_NAMES")
    if len(set(names)) != len(names):
        raise ConfigError(f"joint names repeat: {names}")
    index = {n: i for i, n in enumerate(names)}
    missing = [n for n in names if mirror_name(n) not in index]
    if missing:
        partners = [mirror_name(n) for n in missing]
        raise ConfigError(f"joints {missing} have no mirror partner in the list (need {partners})")
    perm = [index[mirror_name(n)] for n in names]
    return perm, [joint_sign(n) for n in names]


# --- layouts ------------------------------------------------------------------------------


def _grid_flip(kind: str, size: int, name: str) -> list[int]:
    """Permutation of a ``scan:NX,NY`` / ``image:H,W`` entry: reverse the last grid axis."""
    try:
        rows, cols = (int(v) for v in kind.split(":", 1)[1].split(","))
    except ValueError as err:
        raise ConfigError(
            f"entry {name!r}: bad grid kind {kind!r} (want e.g. 'scan:11,11')"
        ) from err
    cell = rows * cols
    if rows <= 0 or cols <= 0:
        raise ConfigError(f"entry {name!r}: grid {kind!r} needs positive sizes")
    if kind.startswith("scan:") and size != cell:
        raise ConfigError(f"entry {name!r}: {kind} needs size {cell}, got {size}")
    if size % cell != 0:  # image: C channels of H x W
        raise ConfigError(f"entry {name!r}: {kind} needs a multiple of {cell}, got {size}")
    idx = torch.arange(size).view(-1, rows, cols).flip(-1)
    return idx.reshape(-1).tolist()


def entry_mirror(
    entry: Mapping[str, Any], joint_names: Sequence[str]
) -> tuple[list[int], list[float]]:
    """Local permutation and signs of one layout entry (indices within the entry).

    Args:
        entry: ``{"name": str, "size": int, "mirror": str, ...}``; other keys are ignored,
            except an optional ``"joint_names"`` for a ``joints`` entry.
        joint_names: Joint list of ``joints`` entries without their own.

    Returns:
        ``(perm, sign)`` of length ``entry["size"]``.

    Raises:
        ConfigError: Unknown kind, missing keys, or a size the kind does not allow.
    """
    try:
        name, size, kind = str(entry["name"]), int(entry["size"]), str(entry["mirror"])
    except KeyError as err:
        raise ConfigError(f"layout entry {dict(entry)} lacks key {err}") from err
    if size <= 0:
        raise ConfigError(f"entry {name!r}: size must be > 0, got {size}")
    if kind in _FIXED:
        perm, sign = _FIXED[kind]
        if size != len(perm):
            raise ConfigError(f"entry {name!r}: mirror {kind!r} needs size {len(perm)}, got {size}")
        return list(perm), list(sign)
    if kind in ("none", "negate"):
        return list(range(size)), [1.0 if kind == "none" else -1.0] * size
    if kind == "joints":
        names = entry.get("joint_names", joint_names)
        if size != len(names):
            raise ConfigError(f"entry {name!r}: 'joints' size {size} != {len(names)} joint names")
        return joint_mirror(names)
    if kind.startswith(("scan:", "image:")):
        return _grid_flip(kind, size, name), [1.0] * size
    raise ConfigError(f"entry {name!r}: unknown mirror kind {kind!r}; choose from {MIRROR_KINDS}")


class LayoutMirror:
    """Mirror of a flat observation vector described by a layout: one gather, one multiply.

    ``mirrored[..., i] = sign[i] * x[..., perm[i]]`` over the whole vector.

    Args:
        layout: Entries ``{"name": str, "size": int, "mirror": str, ...}`` in vector order
            (kinds: :data:`MIRROR_KINDS`).
        joint_names: G1 joints of the ``joints`` entries, in vector order (e.g. the actuated
            joints). Only needed if the layout has such entries.

    Raises:
        ConfigError: An entry is invalid (see :func:`entry_mirror`).
    """

    def __init__(self, layout: Sequence[Mapping[str, Any]], joint_names: Sequence[str] = ()):
        perm: list[int] = []
        sign: list[float] = []
        for entry in layout:
            p, s = entry_mirror(entry, joint_names)
            offset = len(perm)  # entry indices are local: shift them to the entry's slice
            perm += [offset + i for i in p]
            sign += s
        self.names = [str(e["name"]) for e in layout]
        self.perm = torch.tensor(perm, dtype=torch.long)
        """Gather index. Shape: (D,)."""
        self.sign = torch.tensor(sign, dtype=torch.float32)
        """Signs after the gather. Shape: (D,)."""
        self._check_involution()
        self._cache: dict[tuple[torch.device, torch.dtype], tuple[torch.Tensor, torch.Tensor]] = {}

    @property
    def dim(self) -> int:
        """Length ``D`` of the mirrored vector (the sum of the entry sizes)."""
        return int(self.perm.numel())

    def _check_involution(self) -> None:
        # Every kind above is an involution; a failure here is a bug, not a user error.
        if self.dim and (
            not torch.equal(self.perm[self.perm], torch.arange(self.dim))
            or not torch.equal(self.sign * self.sign[self.perm], torch.ones(self.dim))
        ):
            raise ConfigError(f"layout {self.names} does not mirror to an involution")

    def to(self, device: torch.device | str) -> LayoutMirror:
        """Move :attr:`perm` and :attr:`sign` to ``device`` (in place); returns self."""
        self.perm, self.sign = self.perm.to(device), self.sign.to(device)
        self._cache.clear()
        return self

    def _tensors(
        self, device: torch.device, dtype: torch.dtype
    ) -> tuple[torch.Tensor, torch.Tensor]:
        # One copy per (device, dtype): the call is on the PPO hot path.
        key = (device, dtype)
        if key not in self._cache:
            self._cache[key] = (self.perm.to(device), self.sign.to(device=device, dtype=dtype))
        return self._cache[key]

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """Mirror ``x``.

        Args:
            x: Vectors in layout order. Shape: (..., D).

        Returns:
            The mirrored vectors, same dtype and device. Shape: (..., D).

        Raises:
            ShapeError: ``x.shape[-1] != D``.
        """
        if x.dim() == 0 or x.shape[-1] != self.dim:
            raise ShapeError(
                f"x must be (..., {self.dim}) for layout {self.names}, got {tuple(x.shape)}"
            )
        perm, sign = self._tensors(x.device, x.dtype)
        return x.index_select(-1, perm) * sign


# --- rsl-rl -------------------------------------------------------------------------------


class G1Symmetry:
    """Mirror of the env's observation groups and actions, in rsl-rl's augmentation contract.

    Args:
        group_layouts: Layout of every observation group (``{"policy": [...], "critic": [...]}``).
            ``joints`` entries use ``action_joint_names`` unless they carry ``"joint_names"``.
        action_joint_names: Actuated G1 joints in action order (e.g. ``g1.JOINT_NAMES[:12]``).

    Raises:
        ConfigError: A layout entry is invalid or an action joint has no partner.
    """

    def __init__(
        self,
        group_layouts: Mapping[str, Sequence[Mapping[str, Any]]],
        action_joint_names: Sequence[str],
    ):
        names = list(action_joint_names)
        self.groups = {g: LayoutMirror(lay, names) for g, lay in group_layouts.items()}
        self.actions = LayoutMirror(
            [{"name": "actions", "size": len(names), "mirror": "joints"}], names
        )

    def mirror_obs(self, obs: TensorDict) -> TensorDict:
        """Mirror every group of ``obs``.

        Args:
            obs: Observation groups, batch ``[B]``; a group is ``(B, D)`` or ``(B, C, H, W)``
                (flattened per sample for the mirror).

        Returns:
            The mirrored groups, same shapes and batch.

        Raises:
            ConfigError: A group has no layout. ShapeError: A group's size is not its layout's.
        """
        # keys(): iterating a TensorDict walks its batch dimension, not its keys.
        missing = [g for g in obs.keys() if g not in self.groups]  # noqa: SIM118
        if missing:
            raise ConfigError(f"observation groups {missing} have no mirror layout")
        nb = obs.batch_dims
        out = {}
        for g, x in obs.items():
            flat = x.reshape(*x.shape[:nb], -1)
            try:
                out[g] = self.groups[g](flat).reshape(x.shape)
            except ShapeError as err:
                raise ShapeError(f"observation group {g!r}: {err}") from err
        return TensorDict(out, batch_size=obs.batch_size, device=obs.device)

    def mirror_actions(self, actions: torch.Tensor) -> torch.Tensor:
        """Mirror actions. Shape: (..., A) -> (..., A)."""
        return self.actions(actions)

    def augment(
        self, obs: TensorDict | None = None, actions: torch.Tensor | None = None
    ) -> tuple[TensorDict | None, torch.Tensor | None]:
        """Originals followed by their mirrors along the batch (rsl-rl's contract).

        Args:
            obs: Observation groups, batch ``[B]``, or None.
            actions: Shape: (B, A), or None.

        Returns:
            ``(obs_aug, actions_aug)`` with batch ``2B`` (rows ``B:`` are the mirrors of rows
            ``:B``), None where the input was None.
        """
        obs_aug = None if obs is None else torch.cat([obs, self.mirror_obs(obs)], dim=0)
        act_aug = None if actions is None else torch.cat([actions, self.mirror_actions(actions)], 0)
        return obs_aug, act_aug

    def __call__(
        self,
        env: Any = None,
        obs: TensorDict | None = None,
        actions: torch.Tensor | None = None,
        **kwargs: Any,
    ) -> tuple[TensorDict | None, torch.Tensor | None]:
        """:meth:`augment` with the ``data_augmentation_func`` signature (``env`` unused)."""
        return self.augment(obs=obs, actions=actions)


def g1_data_augmentation(
    env: Any = None,
    obs: TensorDict | None = None,
    actions: torch.Tensor | None = None,
    **kwargs: Any,
) -> tuple[TensorDict | None, torch.Tensor | None]:
    """rsl-rl ``data_augmentation_func``: :meth:`G1Symmetry.augment` of ``env.symmetry``.

    Args:
        env: The rsl-rl env; must expose ``symmetry``, a :class:`G1Symmetry`.
        obs: Observation groups, batch ``[B]``, or None.
        actions: Shape: (B, A), or None.
        **kwargs: Ignored (future rsl-rl arguments).

    Returns:
        ``(obs_aug, actions_aug)``, batch ``2B`` (originals then mirrors), None where None.

    Raises:
        ConfigError: ``env`` has no ``symmetry`` of type :class:`G1Symmetry`.
    """
    sym = getattr(env, "symmetry", None)
    if not isinstance(sym, G1Symmetry):
        raise ConfigError(
            f"symmetry augmentation needs env.symmetry to be a G1Symmetry, got {type(sym).__name__}"
        )
    return sym.augment(obs=obs, actions=actions)


def rsl_rl_symmetry_cfg(enabled: bool, mirror_loss_coeff: float = 0.0) -> dict | None:
    """``train_cfg["algorithm"]["symmetry_cfg"]`` for rsl-rl-lib 5.5.1 (None: disabled).

    Data augmentation is always on when enabled; the mirror loss is added when
    ``mirror_loss_coeff > 0``. rsl-rl adds the ``env`` key itself.

    Raises:
        ConfigError: ``mirror_loss_coeff < 0``.
    """
    if mirror_loss_coeff < 0:
        raise ConfigError(f"mirror_loss_coeff must be >= 0, got {mirror_loss_coeff}")
    if not enabled:
        return None
    return {
        "use_data_augmentation": True,
        "use_mirror_loss": mirror_loss_coeff > 0,
        "mirror_loss_coeff": float(mirror_loss_coeff),
        "data_augmentation_func": AUGMENTATION_FUNC,
    }
