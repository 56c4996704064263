"""The experiments of :mod:`training.experiments` are exactly the changes they name.

Each experiment's config (built from the recipe through its parents) is compared with its
parent's as flat ``to_dict`` leaves: the leaves that differ must be the named fields' own
(a dataclass-valued field names all of its leaves), and every named field must change, so an
experiment can neither do more than it says nor be a no-op (two experiments with identical
configs fail here).
"""

import pytest

from torchref.exceptions import ConfigError
from training.config import cpu_walk, get_path, set_path, to_dict
from training.experiments import EXPERIMENTS, RECIPE_EXPERIMENT, experiment


def _leaves(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        out.update(_leaves(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
    return out


def _config_leaves(name: str | None) -> dict:
    cfg = cpu_walk() if name is None else EXPERIMENTS[name].config()
    return _leaves(to_dict(cfg))


def _covers(field: str, leaf: str) -> bool:
    return leaf == field or leaf.startswith(field + ".")


@pytest.mark.parametrize("name", list(EXPERIMENTS))
def test_experiment_changes_exactly_the_fields_it_names(name):
    x = EXPERIMENTS[name]
    mine, parent = _config_leaves(name), _config_leaves(x.parent)
    assert mine.keys() == parent.keys()
    changed = {k for k in mine if mine[k] != parent[k]}
    unnamed = {k for k in changed if not any(_covers(f, k) for f in x.changes)}
    assert not unnamed, f"{name} changes fields it does not name: {sorted(unnamed)}"
    for field in x.changes:
        assert any(_covers(field, k) for k in changed), f"{name}: {field} does not change"


def test_chain_ends_at_the_recipe_and_every_parent_exists():
    names = list(EXPERIMENTS)
    for i, x in enumerate(EXPERIMENTS.values()):
        # parents come first, so the chain has no cycle and the table reads top-down
        assert x.parent is None or names.index(x.parent) < i
    assert _config_leaves(RECIPE_EXPERIMENT) == _config_leaves(None)


def test_experiments_do_not_share_mutable_values():
    a, b = experiment("scaled_clf").config(), experiment("scaled_clf").config()
    a.env.rewards.clf.pelvis.sigma1 = 123.0
    assert b.env.rewards.clf.pelvis.sigma1 != 123.0
    # the stored value is untouched as well
    assert experiment("scaled_clf").config().env.rewards.clf.pelvis.sigma1 != 123.0


def test_unknown_names_raise():
    with pytest.raises(ConfigError, match="unknown experiment"):
        experiment("nonsense")
    with pytest.raises(ConfigError, match="no field 'nonsense'"):
        set_path(cpu_walk(), "env.rewards.nonsense", 1.0)
    with pytest.raises(ConfigError, match="no config section 'nowhere'"):
        get_path(cpu_walk(), "env.nowhere.sigma")


def test_set_path_replaces_frozen_sections():
    cfg = cpu_walk()
    set_path(cfg, "env.consistency.swing_rise_gain", 0.5)
    assert get_path(cfg, "env.consistency.swing_rise_gain") == 0.5
