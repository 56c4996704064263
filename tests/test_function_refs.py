"""Term functions stored by name and parameters (what a data-only checkpoint holds)."""

from __future__ import annotations

import pytest

from torchref.exceptions import CheckpointError, ConfigError
from torchref.terrain.scan import HeightScanSpec
from training.config import cpu_terrain, to_dict
from training.function_refs import function_data, function_from_data, function_ref
from training.obs_terms import HeightScan, base_ang_vel_b


def test_a_module_function_round_trips_by_name():
    assert function_ref(base_ang_vel_b) == "training.obs_terms:base_ang_vel_b"
    assert function_from_data(function_data(base_ang_vel_b)) is base_ang_vel_b


def test_a_parametrised_term_function_round_trips_with_its_parameters():
    scan = HeightScan(HeightScanSpec((5, 3), 0.2, 0.7, 0.5))
    data = function_data(scan)
    assert data == {"function": "training.obs_terms:HeightScan",
                    "params": {"size": [5, 3], "spacing_m": 0.2, "offset_m": 0.7,
                               "clip_m": 0.5}}  # fmt: skip
    assert function_from_data(data) == scan


def test_functions_without_an_importable_name_are_refused():
    def local(x):
        return x

    for func in (lambda x: x, local):
        with pytest.raises(ConfigError, match="no importable name"):
            function_ref(func)


def test_stored_names_that_do_not_import_are_a_checkpoint_error():
    for bad in ("training.obs_terms:no_such_term", "no_such_module:f", "no separator"):
        with pytest.raises(CheckpointError):
            function_from_data(bad)
    with pytest.raises(CheckpointError, match="function, params"):
        function_from_data({"function": "training.obs_terms:HeightScan"})


def test_a_config_as_data_holds_no_code():
    def plain(x) -> bool:
        if isinstance(x, dict):
            return all(isinstance(k, str) and plain(v) for k, v in x.items())
        if isinstance(x, list | tuple):
            return all(plain(v) for v in x)
        return x is None or isinstance(x, bool | int | float | str)

    data = to_dict(cpu_terrain())
    assert plain(data)
    names = [t["func"] for t in data["env"]["observations"]["policy_terms"]]
    assert names[0] == "training.obs_terms:base_ang_vel_b"
    assert names[-1]["function"] == "training.obs_terms:HeightScan"  # the scan, with its grid
