"""The paper's Table III at policy level: unMod-Ref against Ours on flat ground, slopes and stairs.

Each method is an exported policy, run in plain MuJoCo from its ONNX and sidecar on the fixed
terrains of :mod:`torchref.deploy.terrain_eval` (standing starts toward the slope or flight,
0.3-0.6 m/s). A column's error is the mean over its cases of each case's mean normed position
error (the mean over the control steps of the episodes that did not fall, up to success):

* ``flat``: the flat tile;
* ``slopes``: 15 degree slopes up and down;
* ``stairs``: flights of 0.10 m and 0.15 m risers, up and down.

Beside the paper's two numbers per column (foot, CoM, against the policy's own reference) it
reports what the paper does not: falls and success, riser/edge contacts per step, and the errors
against the terrain-consistent reference (what the robot should have done on that terrain), so
the comparison does not rest on the reference each policy was trained to follow.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

from torchref.deploy.terrain_eval import (
    TERRAIN_CASES,
    TerrainCase,
    TerrainResult,
    evaluate_terrains,
)
from torchref.exceptions import ConfigError

COLUMNS: dict[str, tuple[str, ...]] = {
    "flat": ("flat",),
    "slopes": ("slope_up_15", "slope_down_15"),
    "stairs": ("stairs_up_0.10", "stairs_up_0.15", "stairs_down_0.10", "stairs_down_0.15"),
}
"""Table III columns -> the fixed terrain cases averaged into each."""

PAPER_TABLE_III: dict[str, dict[str, tuple[float, float]]] = {
    "unMod-Ref": {"flat": (0.037, 0.020), "slopes": (0.055, 0.027), "stairs": (0.142, 0.083)},
    "Ours": {"flat": (0.038, 0.025), "slopes": (0.053, 0.032), "stairs": (0.074, 0.042)},
    "Ours (Attn)": {"flat": (0.032, 0.021), "slopes": (0.045, 0.032), "stairs": (0.074, 0.045)},
}
"""The paper's Table III: method -> column -> (foot, CoM) mean normed position error (m)."""

STAIRS_FACTOR_GOAL = 0.6
"""The stairs errors of Ours at most this fraction of unMod-Ref's (paper: 0.52 foot, 0.51 CoM)."""
FLAT_SLOPES_TOLERANCE = 0.25
"""Flat and slopes errors of the two methods within this relative difference of each other."""


@dataclass(frozen=True)
class Cell:
    """One method on one Table III column."""

    foot_err_m: float
    """Mean swing-sole error against the policy's own reference (m)."""
    com_err_m: float
    """Mean pelvis error against the policy's own reference CoM (m)."""
    foot_err_consistent_m: float
    """Mean swing-sole error against the terrain-consistent reference (m)."""
    com_err_consistent_m: float
    """Mean pelvis error against the terrain-consistent reference CoM (m)."""
    falls: int
    """Episodes that fell, over the column's cases."""
    episodes: int
    """Episodes run, over the column's cases."""
    success_rate: float
    """Episodes that reached the goal / episodes."""
    edge_contacts_per_step: float
    """Mean over the column's cases of riser/edge contact onsets per gait step."""


def cell(results: list[TerrainResult]) -> Cell:
    """The column cell of a method from its results on the column's cases (means of case
    means; a case where every episode fell has no error and is left out of the error means)."""
    if not results:
        raise ConfigError("a Table III cell needs at least one terrain result")

    def mean(values) -> float:
        finite = [v for v in values if math.isfinite(v)]
        return sum(finite) / len(finite) if finite else math.nan

    episodes = sum(r.episodes for r in results)
    return Cell(
        foot_err_m=mean(r.foot_err_m for r in results),
        com_err_m=mean(r.com_err_m for r in results),
        foot_err_consistent_m=mean(r.foot_err_consistent_m for r in results),
        com_err_consistent_m=mean(r.com_err_consistent_m for r in results),
        falls=sum(r.falls for r in results),
        episodes=episodes,
        success_rate=sum(r.success_rate * r.episodes for r in results) / episodes,
        edge_contacts_per_step=mean(r.edge_contacts_per_step for r in results),
    )


def table(results: dict[str, list[TerrainResult]],
          columns: dict[str, tuple[str, ...]] = COLUMNS) -> dict[str, dict[str, Cell]]:  # fmt: skip
    """Method -> column -> :class:`Cell` from each method's terrain results (by case name).

    Raises:
        ConfigError: A method lacks a case a column needs.
    """
    out = {}
    for method, rs in results.items():
        by_name = {r.terrain: r for r in rs}
        missing = [c for cases in columns.values() for c in cases if c not in by_name]
        if missing:
            raise ConfigError(f"{method} has no results on {missing}")
        out[method] = {col: cell([by_name[c] for c in cases]) for col, cases in columns.items()}
    return out


def evaluate(
    policies: dict[str, str | os.PathLike],
    episodes: int = 32,
    duration_s: float = 25.0,
    columns: dict[str, tuple[str, ...]] = COLUMNS,
    cases: dict[str, TerrainCase] | None = None,
    seed: int = 0,
    nthread: int | None = None,
) -> dict[str, dict[str, Cell]]:
    """Run each method's exported policy on every case of the columns and tabulate.

    Args:
        policies: Method name (e.g. ``"unMod-Ref"``, ``"Ours"``) -> its ``policy.onnx``.
        episodes, duration_s, seed, nthread: As in
            :func:`~torchref.deploy.terrain_eval.evaluate_terrains`.
        columns: Column -> case names.
        cases: The cases by name (default :data:`~torchref.deploy.terrain_eval.TERRAIN_CASES`).
    """
    names = list(dict.fromkeys(c for cs in columns.values() for c in cs))
    results = {
        method: evaluate_terrains(path, names, episodes=episodes, duration_s=duration_s,
                                  seed=seed, nthread=nthread, cases=cases or TERRAIN_CASES)
        for method, path in policies.items()
    }  # fmt: skip
    return table(results, columns)


def load_results(path: str | os.PathLike) -> list[TerrainResult]:
    """The terrain results of a saved ``torchref-eval --terrain ... --out`` JSON.

    Raises:
        ConfigError: The file is not such a result.
    """
    try:
        rows = json.loads(Path(path).read_text())["results"]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise ConfigError(f"{path} is not a torchref-eval --terrain result: {err}") from err
    return [TerrainResult.from_dict(r) for r in rows]


def markdown(tab: dict[str, dict[str, Cell]], paper: bool = True) -> str:
    """Table III's layout (foot and CoM per column) with the paper's rows below, then the
    extra measurements per method and column."""
    cols = list(next(iter(tab.values())))
    head = "| method | " + " | ".join(f"foot {c}" for c in cols) + " | "
    head += " | ".join(f"CoM {c}" for c in cols) + " |"
    lines = [head, "|" + "---|" * (1 + 2 * len(cols))]
    for method, cells in tab.items():
        foot = " | ".join(f"{cells[c].foot_err_m:.3f}" for c in cols)
        com = " | ".join(f"{cells[c].com_err_m:.3f}" for c in cols)
        lines.append(f"| {method} (measured) | {foot} | {com} |")
    if paper:
        for method, cells in PAPER_TABLE_III.items():
            if set(cols) <= set(cells):
                foot = " | ".join(f"{cells[c][0]:.3f}" for c in cols)
                com = " | ".join(f"{cells[c][1]:.3f}" for c in cols)
                lines.append(f"| {method} (paper) | {foot} | {com} |")
    lines += ["", "| method | column | falls | success | edge contacts / step | vs consistent ref: "
              "foot / CoM m |", "|---|---|---|---|---|---|"]  # fmt: skip
    for method, cells in tab.items():
        for c in cols:
            x = cells[c]
            lines.append(
                f"| {method} | {c} | {x.falls} / {x.episodes} | {x.success_rate:.2f} | "
                f"{x.edge_contacts_per_step:.3f} | "
                f"{x.foot_err_consistent_m:.3f} / {x.com_err_consistent_m:.3f} |"
            )
    return "\n".join(lines)


def conclusion(tab: dict[str, dict[str, Cell]], ours: str = "Ours",
               unmod: str = "unMod-Ref") -> str:  # fmt: skip
    """Whether the measured table reproduces the paper's claim, computed from its numbers: the
    stairs errors of ``ours`` at most :data:`STAIRS_FACTOR_GOAL` of ``unmod``'s, flat and slopes
    within :data:`FLAT_SLOPES_TOLERANCE` of each other."""
    if ours not in tab or unmod not in tab:
        return f"No comparison: the table needs both {ours!r} and {unmod!r}, has {sorted(tab)}."
    o, u = tab[ours], tab[unmod]
    foot = o["stairs"].foot_err_m / u["stairs"].foot_err_m
    com = o["stairs"].com_err_m / u["stairs"].com_err_m
    if not (math.isfinite(foot) and math.isfinite(com)):
        return "No comparison on stairs: a method fell on every stairs episode."
    close = {
        c: abs(o[c].foot_err_m / u[c].foot_err_m - 1) <= FLAT_SLOPES_TOLERANCE
        and abs(o[c].com_err_m / u[c].com_err_m - 1) <= FLAT_SLOPES_TOLERANCE
        for c in ("flat", "slopes") if c in o
    }  # fmt: skip
    stairs_ok = foot <= STAIRS_FACTOR_GOAL and com <= STAIRS_FACTOR_GOAL
    verdict = "reproduces" if stairs_ok and all(close.values()) else "does not reproduce"
    return (
        f"On stairs {ours}'s errors are {foot:.2f}x (foot) and {com:.2f}x (CoM) those of {unmod} "
        f"(paper: 0.52x / 0.51x; goal <= {STAIRS_FACTOR_GOAL}x); flat and slopes within "
        f"{FLAT_SLOPES_TOLERANCE:.0%}: {close}. The measured table {verdict} the paper's claim."
    )
