"""The term records the config lists: :class:`ObsTerm` and :class:`RewardTerm`.

They are plain data (a name, a function, how to weigh or scale it), below both the config that
holds the lists and the modules whose functions they name (:mod:`training.obs_terms`,
:mod:`training.reward_terms`), so neither imports the other in a loop. A term's function is
typed loosely here (``Callable[..., ...]``): its argument is the inputs record of the module
that defines it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class ObsTerm:
    """One observation term: ``scale * noised(func(inputs))`` (the noise on the actor only)."""

    name: str
    """Name in the layouts and the sidecar (the deployment loop computes it by this name)."""
    func: Callable[..., torch.Tensor]
    """The noise-free, unscaled value of one :class:`training.obs_terms.ObsInputs`. Shape:
    (B, size)."""
    size: int | str
    """Width: a number, ``"actions"`` (the number of driven joints) or ``"height_scan"``."""
    mirror: str
    """How the left/right mirror maps it (:mod:`training.symmetry`; ``{nx},{ny}``: the height
    scan's grid)."""
    scale: float | str = 1.0
    """Scale, or the :class:`~training.config.ObservationConfig` field that holds it."""
    noise: str | float | None = None
    """The uniform noise half range of the actor's copy (before scaling): a number, or the
    :class:`~training.config.ObservationConfig` field that holds it; None: no noise (e.g.
    computed values)."""
    encoder_offset: bool = False
    """The actor's copy carries the per-env joint-encoder offsets (randomisation)."""
    when: Callable[..., bool] | None = None
    """Present only where this holds of the :class:`~training.config.EnvConfig` (None: always)."""
    frame: str = ""
    """Frame of the value, for the sidecar."""
    formula: str = ""
    """How a deployment computes the noise-free value (``{T}``: the step period)."""


TermValue = torch.Tensor | dict[str, torch.Tensor]


@dataclass(frozen=True)
class RewardTerm:
    """One reward term: ``weight * func(inputs)``, times the control period unless one-off."""

    name: str
    """Name in the logs (``/reward/<name>``) and the episode sums; a term returning a dict is
    logged as ``<name>_<key>`` per entry."""
    func: Callable[..., TermValue]
    """The unweighted term of one :class:`training.reward_terms.RewardInputs`: (B,), or a dict
    of (B,) (the CLF term: one per objective)."""
    weight: float | str
    """Weight per second, or the name of the :class:`~training.config.RewardConfig` field that
    holds it."""
    optional: bool = True
    """Not computed (nor logged) while its weight is 0; the built-in regularisers, CLF and fall
    terms are not optional, so a zeroed one still shows in the logs as a zero sum."""
    per_second: bool = True
    """Multiply by the control period (False: a one-off value such as the fall penalty)."""
    per_clf_objective: bool = False
    """``func`` returns one value per CLF objective (names ``<name>_<objective>``)."""
