"""``torchref-navigate``: the exported policy driven through a course by the CBF-MPC in MuJoCo.

Examples::

    torchref-navigate --policy policies/g1_flat_walk/policy.onnx --course default --out run.npz
    torchref-navigate --course random:7 --json metrics.json
    torchref-navigate --course random:0..19 --table            # the docs' 20-scene table
    torchref-navigate --course my_course.json                  # a Course.to_dict() file
    torchref-navigate --course default --write-course default.json   # write the course only

One run prints one JSON line of metrics (:meth:`training.navigation.NavigationRun.metrics`);
``--out`` saves the traces for the viser navigation view
(``python -m viz.navigation_dashboard --replay run.npz``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from planners.course import load_course
from planners.simulation import SimConfig
from planners.solvers import plan_solver_names
from torchref.cli import run_cli
from torchref.exceptions import ConfigError
from training.navigation import (
    NavigationConfig,
    navigate,
    navigation_cost,
    navigation_tracking,
)

DEFAULT_POLICY = "policies/g1_flat_walk/policy.onnx"
"""The shipped walking policy."""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="torchref-navigate", description=__doc__.split("\n")[0])
    p.add_argument("--policy", default=DEFAULT_POLICY, help="policy.onnx (sidecar next to it)")
    p.add_argument("--course", default="default",
                   help="default | short | random:SEED | random:A..B | PATH.json")  # fmt: skip
    p.add_argument("--out", help="save the run's traces (.npz; one course only)")
    p.add_argument("--json", help="write the metrics (a list for several courses) as JSON")
    p.add_argument("--table", action="store_true", help="print a markdown table at the end")
    p.add_argument("--write-course", help="write the course as JSON and exit")
    p.add_argument("--solver", default="osqp", choices=plan_solver_names())
    p.add_argument("--max-time-s", type=float, default=400.0, help="time limit per run")
    p.add_argument("--seed", type=int, default=0, help="seed of the start's leg offsets")
    p.add_argument(
        "--paper-tracker",
        action="store_true",
        help="the paper's memoryless tracker (no filters, no rate limit)",
    )
    p.add_argument("--paper-cost", action="store_true",
                   help="the paper's MPC weights (no yaw-rate or consistency weights)")  # fmt: skip
    return p


def course_names(spec: str) -> list[str]:
    """``random:A..B`` -> ``random:A`` ... ``random:B``; anything else is one name."""
    if spec.startswith("random:") and ".." in spec:
        try:
            a, b = (int(v) for v in spec.split(":", 1)[1].split(".."))
        except ValueError as err:
            raise ConfigError(f"--course range must be random:A..B, got {spec!r}") from err
        if b < a:
            raise ConfigError(f"--course range is empty: {spec!r}")
        return [f"random:{i}" for i in range(a, b + 1)]
    return [spec]


def table(rows: list[dict]) -> str:
    """Markdown table of run metrics (one row per course)."""
    head = ("| course | reached | time s | path m | falls | contacts | min clearance m | "
            "yaw flips / 10 s | tracking err (vx, vy, wz) |")  # fmt: skip
    out = [head, "|" + "---|" * 9]
    for r in rows:
        err = ", ".join(f"{e:.2f}" for e in r["tracking_error"])
        out.append(
            f"| {r['course']} | {'yes' if r['reached'] else 'no'} | {r['time_s']:.1f} | "
            f"{r['path_length_m']:.1f} | {r['falls']} | {r['contacts']} | "
            f"{r['min_clearance_m']:.2f} | {r['yaw_flips_per_10s']:.2f} | ({err}) |"
        )
    n = len(rows)
    ok = sum(r["reached"] and r["contacts"] == 0 and r["falls"] == 0 for r in rows)
    out.append(f"\n{ok}/{n} reached with 0 contacts and 0 falls")
    return "\n".join(out)


def _validate(args: argparse.Namespace, names: list[str]) -> None:
    if not Path(args.policy).is_file():
        raise ConfigError(f"--policy: no such file {args.policy!r}")
    if not args.max_time_s > 0:
        raise ConfigError(f"--max-time-s must be > 0, got {args.max_time_s}")
    if args.out and len(names) > 1:
        raise ConfigError("--out saves one run: give one --course")


def _main() -> None:
    args = _parser().parse_args()
    names = course_names(args.course)
    courses = [load_course(n) for n in names]  # every course is checked before any run
    if args.write_course:
        if len(courses) != 1:
            raise ConfigError("--write-course writes one course: give one --course")
        print(courses[0].save(args.write_course))
        return
    _validate(args, names)
    tracking = navigation_tracking(paper=args.paper_tracker)
    cfg = NavigationConfig(tracking=tracking, sim=SimConfig(max_time_s=args.max_time_s),
                           solver=args.solver, seed=args.seed,
                           mpc_kwargs=navigation_cost(paper=args.paper_cost))  # fmt: skip
    rows = []
    for name, course in zip(names, courses, strict=True):
        run = navigate(args.policy, course, cfg)
        row = {"course": name, **run.metrics()}
        rows.append(row)
        print(json.dumps(row), flush=True)
        if args.out:
            print(f"saved {run.save_npz(args.out)}", file=sys.stderr)
    if args.json:
        Path(args.json).write_text(json.dumps(rows[0] if len(rows) == 1 else rows, indent=1))
    if args.table:
        print(table(rows))


def main() -> None:
    """Console entry point (one-line errors, ``--debug`` for the traceback)."""
    run_cli("torchref-navigate", _main)


if __name__ == "__main__":
    main()
