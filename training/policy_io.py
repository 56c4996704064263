"""Rebuild a trained actor from a checkpoint (for export and play)."""

from __future__ import annotations

import dataclasses
import os

from rsl_rl.utils import resolve_class

from torchref.consistency import ConsistencyConfig
from training import checkpoint, reward_terms
from training.config import TrainConfig, rsl_rl_train_cfg, variant
from training.env import G1Env


def config_from_checkpoint(ckpt: dict) -> TrainConfig:
    """The run configuration stored in a checkpoint, onto the variant's typed defaults."""
    cfg = variant(ckpt.get("variant", "ours"))
    stored = ckpt.get("config") or {}
    _update(cfg, stored)
    _migrate(cfg, stored)
    return cfg


LEGACY_DEFAULTS = {("env", "consistency"): ConsistencyConfig}
"""Fields added after checkpoints were written whose variant default changed what the policy
was trained on: a stored config without them takes the value every run had before the field
existed (here: the paper's sole-point reference), not today's factory value."""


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
            # asdict turned the reward / observation terms into dicts (their functions pickled
            # by reference): rebuild them as the typed terms of the defaults.
            kind = type(cur[0])
            setattr(obj, f.name, tuple(kind(**t) if isinstance(t, dict) else t for t in new))
        elif isinstance(cur, tuple) and isinstance(new, list):
            setattr(obj, f.name, tuple(new))
        elif not dataclasses.is_dataclass(cur):
            setattr(obj, f.name, new)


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
