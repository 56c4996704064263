"""Rebuild a trained actor from a checkpoint (for export and play)."""

from __future__ import annotations

import dataclasses
import os
import warnings
from pathlib import Path

from rsl_rl.utils import resolve_class

from torchref.consistency import ConsistencyConfig
from torchref.exceptions import CheckpointError
from training import checkpoint, reward_terms
from training.config import TrainConfig, rsl_rl_train_cfg, to_dict
from training.env import G1Env
from training.function_refs import function_from_data


def config_from_checkpoint(ckpt: dict) -> TrainConfig:
    """The run configuration stored in a checkpoint, rebuilt from the stored data alone (no
    variant factory: a custom variant loads as trained).

    Every stored field goes onto the typed defaults of :class:`TrainConfig`; term functions
    stored by name are imported again. A field the checkpoint lacks (it predates the field)
    takes the value every run had before the field existed where :data:`LEGACY_DEFAULTS` says
    so, else the field's default, with a warning that names it.

    Raises:
        CheckpointError: No stored config, or a stored term function that does not import.
    """
    stored = ckpt.get("config")
    if not isinstance(stored, dict) or not stored:
        raise CheckpointError("the checkpoint stores no run config")
    cfg = TrainConfig()
    _update(cfg, stored)
    _migrate(cfg, stored)
    missing = [m for m in _missing_fields(cfg, stored) if m not in _LEGACY_PATHS]
    if missing:
        warnings.warn(
            f"the checkpoint predates config fields {missing}: they take today's defaults",
            stacklevel=2,
        )
    return cfg


def _missing_fields(obj, d: dict, prefix: str = "") -> list[str]:
    """Dotted paths of the dataclass fields of ``obj`` that the stored dict ``d`` lacks."""
    out = []
    for f in dataclasses.fields(obj):
        path = f"{prefix}{f.name}"
        if f.name not in d:
            out.append(path)
        elif dataclasses.is_dataclass(getattr(obj, f.name)) and isinstance(d[f.name], dict):
            out += _missing_fields(getattr(obj, f.name), d[f.name], f"{path}.")
    return out


LEGACY_DEFAULTS = {("env", "consistency"): ConsistencyConfig}
"""Fields added after checkpoints were written whose variant default changed what the policy
was trained on: a stored config without them takes the value every run had before the field
existed (here: the paper's sole-point reference), not today's factory value."""


_LEGACY_PATHS = {".".join(p) for p in LEGACY_DEFAULTS}


def _migrate(cfg, stored: dict) -> None:
    for path, legacy in LEGACY_DEFAULTS.items():
        node, d = cfg, stored
        for name in path[:-1]:
            node, d = getattr(node, name), d.get(name, {})
        if path[-1] not in d:
            setattr(node, path[-1], legacy())
    _add_newer_reward_terms(cfg, stored.get("env", {}).get("rewards", {}))


def _add_newer_reward_terms(cfg, stored_rewards: dict) -> None:
    """Built-in reward terms whose weight field postdates the checkpoint join its stored term
    list, at their default position: a stored list replaces the defaults, so without this a
    loaded config that sets a new term's weight (``cfg.env.rewards.swing_land = 3``) would
    silently not compute it. They are optional terms at weight 0 unless set, so a plain load is as
    trained."""
    if not stored_rewards.get("terms"):
        return
    rc = cfg.env.rewards
    names = {t.name for t in rc.terms}
    builtin = reward_terms.default_terms()
    newer = [
        t for t in builtin
        if isinstance(t.weight, str) and t.weight not in stored_rewards and t.name not in names
    ]  # fmt: skip
    terms = list(rc.terms)
    defaults = [t.name for t in builtin]
    for term in newer:
        # After the last stored term that precedes it in the default order (else first).
        before = set(defaults[: defaults.index(term.name)])
        at = max((i + 1 for i, t in enumerate(terms) if t.name in before), default=0)
        terms.insert(at, term)
    rc.terms = tuple(terms)


def _update(obj, d: dict) -> None:
    for f in dataclasses.fields(obj):
        if f.name not in d:
            continue
        cur, new = getattr(obj, f.name), d[f.name]
        if dataclasses.is_dataclass(cur) and isinstance(new, dict):
            if cur.__dataclass_params__.frozen:
                known = {k: tuple(v) if isinstance(v, list) else v for k, v in new.items()
                         if k in {g.name for g in dataclasses.fields(cur)}}  # fmt: skip
                setattr(obj, f.name, dataclasses.replace(cur, **known))
            else:
                _update(cur, new)
        elif _is_term_list(cur) and isinstance(new, list | tuple):
            # The reward / observation terms are stored as dicts: rebuild them as the typed
            # terms of the defaults, their functions imported by name.
            kind = type(cur[0])
            setattr(obj, f.name, tuple(_term(kind, t) if isinstance(t, dict) else t for t in new))
        elif isinstance(cur, tuple) and isinstance(new, list):
            setattr(obj, f.name, tuple(new))
        elif not dataclasses.is_dataclass(cur):
            setattr(obj, f.name, new)


TERM_FUNCTION_FIELDS = ("func", "when")
"""Fields of a term that hold functions (stored as ``"module:qualname"``; checkpoints from
before the data-only format hold the pickled functions themselves)."""


def _term(kind: type, stored: dict):
    # A function stored by name is a str or a {function, params} dict; an older checkpoint's
    # is the unpickled function itself.
    by_name = {
        k for k, v in stored.items() if k in TERM_FUNCTION_FIELDS and isinstance(v, str | dict)
    }
    return kind(**{k: function_from_data(v) if k in by_name else v for k, v in stored.items()})


def _is_term_list(value) -> bool:
    return isinstance(value, tuple) and bool(value) and dataclasses.is_dataclass(value[0])


def load_actor(
    path: str | os.PathLike, num_envs: int = 1, device: str = "cpu", compile_env: bool = False
):
    """``(actor, env, cfg)``: the checkpoint's actor (eval mode) and a small env of its config.

    The env provides the observation shapes the actor was built with (and can run it). It runs
    eagerly unless ``compile_env`` (training checkpoints store ``compile=True``; compiling a
    small, short-lived env costs minutes and saves little).
    """
    ckpt = checkpoint.load(path, map_location=device)
    cfg = config_from_checkpoint(ckpt)
    cfg.env.num_envs = num_envs
    cfg.env.device = device
    cfg.env.sim.backend = "rollout" if device == "cpu" else cfg.env.sim.backend
    cfg.env.compile = compile_env
    env = G1Env(cfg.env)
    return actor_for_env(ckpt, cfg, env, device), env, cfg


def actor_for_env(ckpt: dict, cfg: TrainConfig, env: G1Env, device: str = "cpu"):
    """The checkpoint's actor (eval mode), built for ``env``'s observation shapes."""
    train_cfg = rsl_rl_train_cfg(cfg, depth=cfg.env.observations.depth)
    cls, kw = resolve_class(train_cfg["actor"])
    actor = cls(env.get_observations(), train_cfg["obs_groups"], "actor", env.num_actions, **kw)
    actor.load_state_dict(ckpt["actor_state_dict"])
    return actor.to(device).eval()


def upgrade_checkpoint(src: str | os.PathLike, dst: str | os.PathLike | None = None) -> Path:
    """Rewrite a checkpoint of the earlier format (term functions pickled) as a data-only one
    (:mod:`training.checkpoint`), its config rebuilt by :func:`config_from_checkpoint` and
    stored by name; the weights, optimiser state, iteration and curriculum levels are kept.

    Args:
        src: The checkpoint. dst: Where to write (default: over ``src``, atomically).
    """
    ckpt = checkpoint.load(src)
    ckpt["config"] = to_dict(config_from_checkpoint(ckpt))
    return checkpoint.save_atomic(ckpt, src if dst is None else dst)
