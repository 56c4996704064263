"""Warm starts across observation layouts: a new run's networks from an older policy.

A terrain policy reads everything the flat policy reads plus a height scan. Starting it from
the flat policy means copying every weight, and for the first layer of the actor and the
critic (and their observation normalisers) mapping each input column by the observation term
it belongs to: a term of the new layout that the old one has (same name and width) takes the
old columns, a new term gets zero weights (and a mean-0 / std-1 normaliser), so the warm-started
network computes exactly the old function at iteration 0 and the new inputs start to matter
only as PPO moves their weights away from zero.
"""

from __future__ import annotations

import torch

from torchref.exceptions import CheckpointError
from training import obs_terms
from training.config import ACTUATED_SETS, TrainConfig


def input_layouts(cfg: TrainConfig) -> dict[str, list[tuple[str, int]]]:
    """``{"actor": [(term, width), ...], "critic": [...]}`` of the 1-D inputs of ``cfg``'s
    networks (the actor reads the ``policy`` group, the critic the ``critic`` group)."""
    e = cfg.env
    n_a = len(ACTUATED_SETS[e.actuated_joints])
    oc = e.observations
    actor = obs_terms.layout(oc.policy_terms, e, n_a)
    critic = obs_terms.layout(oc.policy_terms + oc.critic_terms, e, n_a)
    return {
        "actor": [(t["name"], int(t["size"])) for t in actor],
        "critic": [(t["name"], int(t["size"])) for t in critic],
    }


def _column_map(old: list[tuple[str, int]], new: list[tuple[str, int]]) -> list[int | None]:
    """For every new input column, the old column it copies (None: a new term). Terms match
    by name and width (the critic sees its own 11 x 11 ``height_scan`` besides the actor's)."""
    start, at = {}, 0
    for key in old:
        start.setdefault(key, at)
        at += key[1]
    cols: list[int | None] = []
    for key in new:
        hit = start.get(key)
        cols.extend(range(hit, hit + key[1]) if hit is not None else [None] * key[1])
    return cols


def _map_columns(t: torch.Tensor, cols: list[int | None], fill: float) -> torch.Tensor:
    """``t`` with its last dimension rearranged to ``cols`` (``fill`` where None)."""
    out = torch.full((*t.shape[:-1], len(cols)), fill, dtype=t.dtype, device=t.device)
    new = [i for i, c in enumerate(cols) if c is not None]
    if new:
        out[..., new] = t[..., [cols[i] for i in new]]
    return out


def remap_state_dict(state: dict, old: list[tuple[str, int]], new: list[tuple[str, int]]) -> dict:
    """An rsl-rl ``MLPModel`` state dict moved from the ``old`` input layout to ``new``.

    Args:
        state: The old model's state dict (``mlp.0.weight`` is the first layer, (H, n_old);
            ``obs_normalizer._mean`` / ``_var`` / ``_std`` are (1, n_old)).
        old: ``(term, width)`` of the old inputs in order.
        new: ``(term, width)`` of the new inputs in order.

    Returns:
        The new state dict: first-layer columns and normaliser statistics of shared terms
        copied, zero weights and mean 0 / variance 1 for new terms, every other tensor as it was.

    Raises:
        CheckpointError: The state dict's input width is not the old layout's.
    """
    n_old = sum(s for _, s in old)
    w = state.get("mlp.0.weight")
    if w is None or w.shape[-1] != n_old:
        got = None if w is None else tuple(w.shape)
        raise CheckpointError(f"first layer {got} does not match the old layout's {n_old} inputs")
    cols = _column_map(old, new)
    out = dict(state)
    out["mlp.0.weight"] = _map_columns(w, cols, 0.0)
    for key, fill in (("_mean", 0.0), ("_var", 1.0), ("_std", 1.0)):
        name = f"obs_normalizer.{key}"
        if name in state:
            out[name] = _map_columns(state[name], cols, fill)
    return out


def warm_start(ckpt: dict, old_cfg: TrainConfig, new_cfg: TrainConfig) -> dict:
    """The actor and critic state dicts of ``ckpt`` (trained with ``old_cfg``) for ``new_cfg``.

    Returns:
        ``{"actor_state_dict": ..., "critic_state_dict": ...}`` (no optimiser state: the new
        run's Adam starts fresh, as its parameters changed shape).

    Raises:
        CheckpointError: The hidden layers or the actions differ (only inputs may change).
    """
    if old_cfg.env.actuated_joints != new_cfg.env.actuated_joints:
        raise CheckpointError("a warm start keeps the driven joints (env.actuated_joints)")
    for name in ("actor_hidden", "critic_hidden", "actor"):
        if getattr(old_cfg.policy, name) != getattr(new_cfg.policy, name):
            raise CheckpointError(f"a warm start keeps the networks (policy.{name} differs)")
    old, new = input_layouts(old_cfg), input_layouts(new_cfg)
    return {
        "actor_state_dict": remap_state_dict(ckpt["actor_state_dict"], old["actor"], new["actor"]),
        "critic_state_dict": remap_state_dict(
            ckpt["critic_state_dict"], old["critic"], new["critic"]
        ),
    }
