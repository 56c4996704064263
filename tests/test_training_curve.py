"""The training-curve figure: per-step CLF reward = episode sum / episode length (golden)."""

from __future__ import annotations

import numpy as np

from training.run_scalars import merge_segments
from viz.plots import training as curve


def _scalars():
    # Episodes twice as long at the end with twice the episode sum: the per-step reward is flat.
    its = list(range(10))
    length = [50.0] * 5 + [100.0] * 5
    sums = [0.5] * 5 + [1.0] * 5
    sc = {"Train/mean_episode_length": [[i, v] for i, v in zip(its, length)]}
    for o in curve.OBJECTIVES:
        sc[f"/reward/clf_{o}"] = [[i, v] for i, v in zip(its, sums)]
    return sc


def test_per_step_reward_divides_by_episode_length():
    it, r = curve.per_step(_scalars(), "pelvis")
    assert np.allclose(r, 0.01)  # 0.5 / 50 = 1.0 / 100
    s = curve.summarize(_scalars(), tenth=0.2)
    assert s["/reward/clf_pelvis"] == (0.5, 1.0)  # rises with the episode length alone
    assert np.allclose(s["per_step/clf_pelvis"], (0.01, 0.01))
    assert s["Train/mean_episode_length"] == (50.0, 100.0)


def test_plot_writes_a_png(tmp_path):
    out = curve.plot(_scalars(), "synthetic", tmp_path / "c.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_resumed_segments_merge_into_one_curve_the_later_winning():
    # Segment 1 logged 0..9, its run was resumed from the checkpoint of iteration 6 (segment 2:
    # 6..11): iterations 6-9 of segment 1 are dropped, one curve of 12 points remains.
    one = {"Train/mean_episode_length": [[i, 1.0] for i in range(10)]}
    two = {"Train/mean_episode_length": [[i, 2.0] for i in range(6, 12)],
           "/curriculum/level": [[i, 0.5] for i in range(6, 12)],
           # rsl-rl's wall-clock tags: stepped by seconds (3), not iterations.
           "Train/mean_episode_length/time": [[3, 2.0]]}  # fmt: skip
    merged, resumes = merge_segments([one, two])
    rows = merged["Train/mean_episode_length"]
    assert [r[0] for r in rows] == list(range(12))
    assert [r[1] for r in rows] == [1.0] * 6 + [2.0] * 6
    assert merged["/curriculum/level"] == [[i, 0.5] for i in range(6, 12)]
    assert resumes == [6] and "Train/mean_episode_length/time" not in merged
