"""Training-curve figure of a run folder's tensorboard scalars: the CLF reward per episode, the
same per control step (episode sum / episode length: whether tracking improves, not only
survival) and the episode length; for a terrain run, a fourth panel with the curriculum level
(mean, and per terrain type where the run logged it).

    python -m viz.plots.training --run logs/ours --out docs/img/training_cpu_curve.png

A run resumed into new folders is one curve: pass its folders in order (``--run A --run B``);
where a later segment re-logs iterations of an earlier one, the later wins, and a dotted line
marks each resume.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

OBJECTIVES = ("pelvis", "swing_foot", "joints")


def _series(scalars: dict, tag: str) -> tuple[np.ndarray, np.ndarray]:
    rows = np.asarray(scalars.get(tag, []), dtype=float).reshape(-1, 2)
    return rows[:, 0], rows[:, 1]


def per_step(scalars: dict, objective: str) -> tuple[np.ndarray, np.ndarray]:
    """CLF reward of ``objective`` per control step: episode sum / episode length (steps)."""
    it, total = _series(scalars, f"/reward/clf_{objective}")
    it_len, length = _series(scalars, "Train/mean_episode_length")
    if not it.size or not it_len.size:
        return it, total
    return it, total / np.maximum(np.interp(it, it_len, length), 1.0)


def summarize(scalars: dict, tenth: float = 0.1) -> dict:
    """First-tenth and last-tenth means of the plotted curves (for the README's numbers)."""
    curves = {tag: _series(scalars, tag)[1] for tag in
              [f"/reward/clf_{o}" for o in OBJECTIVES] + ["Train/mean_episode_length"]}  # fmt: skip
    curves.update({f"per_step/clf_{o}": per_step(scalars, o)[1] for o in OBJECTIVES})
    out = {}
    for tag, v in curves.items():
        if v.size:
            k = max(1, int(tenth * v.size))
            out[tag] = (float(v[:k].mean()), float(v[-k:].mean()))
    return out


def plot(
    scalars: dict,
    title: str,
    out_path: Path,
    control_dt: float = 0.02,
    resumes: tuple[int, ...] = (),
) -> Path:
    """Three panels over PPO iterations (four with curriculum levels), a dotted line at each
    iteration in ``resumes``; writes ``out_path``."""
    levels = sorted(
        t for t in scalars if t.startswith("/curriculum/level") and "level_change" not in t
    )
    fig, axes = plt.subplots(1, 3 + bool(levels), figsize=(13 + 4 * bool(levels), 3.4))
    for o in OBJECTIVES:
        axes[0].plot(*_series(scalars, f"/reward/clf_{o}"), label=o.replace("_", " "))
        axes[1].plot(*per_step(scalars, o), label=o.replace("_", " "))
    axes[0].set_ylabel("CLF reward per episode")
    axes[1].set_ylabel("CLF reward per control step")
    it, steps = _series(scalars, "Train/mean_episode_length")
    axes[2].plot(it, steps * control_dt)
    axes[2].set_ylabel("mean episode length (s)")
    for tag in levels:
        name = tag.removeprefix("/curriculum/level").removeprefix("_") or "mean"
        axes[3].plot(*_series(scalars, tag), label=name, lw=2.0 if name == "mean" else 0.8)
    if levels:
        axes[3].set_ylabel("curriculum level")
        axes[3].legend(fontsize=7)
    for ax in axes:
        ax.set_xlabel("PPO iteration")
        for it in resumes:
            ax.axvline(it, color="0.5", ls=":", lw=0.8)
    axes[0].legend()
    fig.suptitle(title)
    fig.tight_layout()
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=100)
    plt.close(fig)
    return out_path


def main() -> None:
    from training.run_scalars import export_scalars, merge_segments

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument(
        "--run",
        required=True,
        action="append",
        help="run folder with tensorboard events; repeat for resumed segments",
    )
    parser.add_argument("--out", default="training_curve.png")
    parser.add_argument("--title", default="")
    args = parser.parse_args()
    scalars, resumes = merge_segments([export_scalars(Path(r)) for r in args.run])
    print(plot(scalars, args.title or args.run[-1], Path(args.out), resumes=tuple(resumes)))
    for tag, (first, last) in summarize(scalars).items():
        print(f"{tag}: first tenth {first:.3f} -> last tenth {last:.3f}")


if __name__ == "__main__":
    main()
