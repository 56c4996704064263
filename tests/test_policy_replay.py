"""Policy replay view: loading and validating a sim-to-sim recording, its forward kinematics,
and the viser view driven programmatically (no browser, no policy: a synthetic recording of the
standing pose sliding forward, written by the runner's own ``EvalReport.save_npz``)."""

from __future__ import annotations

import numpy as np
import pytest

import viz.dashboard_robot
from tests.viser_scene import scene_node_names
from torchref.deploy import EvalReport, Recording
from torchref.exceptions import CheckpointError, ConfigError
from torchref.robots.g1 import SOLE_OFFSET_B
from torchref.robots.g1_scene import model_info
from viz import policy_replay
from viz.dashboard_robot import BodyMesh
from viz.dashboard_server import start_server, stop_server
from viz.policy_replay import ROOT, PolicyReplayView, forward_kinematics, load_replay

DT = 0.02
"""Control period of the synthetic recordings (s)."""


def _recording(T: int, flip_every: int) -> Recording:
    """The ``knees_bent`` pose with the soles on z = 0, moved 1 cm forward per frame; the stance
    side flips every ``flip_every`` frames (right stance first, as the runner starts)."""
    info = model_info(policy_replay._model())
    q0 = info.default_qpos.copy()
    q0[2] = info.standing_height
    k = np.arange(T)
    qpos = np.tile(q0, (T, 1))
    qpos[:, 0] += 0.01 * k
    stance_left = (k // flip_every) % 2 == 1
    swing_y = np.where(stance_left, -0.12, 0.12)  # left stance: the right foot swings
    return Recording(
        time=DT * k,
        qpos=qpos,
        ref_com_pos_w=qpos[:, :3] + np.array([0.0, 0.0, -0.05]),
        ref_swing_pos_w=np.stack([0.01 * k + 0.1, swing_y, np.full(T, 0.05)], axis=1),
        swing_sole_pos_w=np.stack([0.01 * k, swing_y, np.full(T, 0.04)], axis=1),
        stance_left=stance_left,
        phase_time=DT * (k % flip_every),
        actions=np.zeros((T - 1, 29), np.float32),
    )


@pytest.fixture(scope="module")
def npz_path(tmp_path_factory):
    recs = {"walk": _recording(50, 20), "0:0:0.2": _recording(30, 20)}  # 2 and 1 switches
    report = EvalReport(policy="synthetic.onnx", variant="", results=[], recordings=recs)
    return report.save_npz(tmp_path_factory.mktemp("replay") / "run.npz")


@pytest.fixture(scope="module")
def replays(npz_path):
    return load_replay(npz_path)


def test_load_replay_shapes(replays):
    assert list(replays) == ["walk", "0:0:0.2"]
    r = replays["walk"]
    assert r.num_frames == 50 and r.dt == pytest.approx(DT)
    assert r.recording.qpos.shape == (50, 36) and r.recording.actions.shape == (49, 29)
    for a in (r.recording.ref_com_pos_w, r.recording.ref_swing_pos_w, r.recording.swing_sole_pos_w):
        assert a.shape == (50, 3)
    assert r.recording.stance_left.dtype == bool and r.recording.phase_time.shape == (50,)
    L = len(r.poses.body_names)
    assert r.poses.wxyz.shape == (50, L, 4) and r.poses.xyz.shape == (50, L, 3)
    assert r.poses.sole_pos_w.shape == (50, 2, 3) and r.diverged_at is None
    np.testing.assert_array_equal(r.stance_switches, [20, 40])
    assert replays["0:0:0.2"].num_frames == 30


def test_load_replay_typed_errors(npz_path, tmp_path):
    with pytest.raises(CheckpointError, match="no replay recording"):
        load_replay(tmp_path / "missing.npz")
    arrays = dict(np.load(npz_path))
    del arrays["walk/phase_time"]
    np.savez(tmp_path / "no_key.npz", **arrays)
    with pytest.raises(CheckpointError, match="'walk' lacks \\['phase_time'\\]"):
        load_replay(tmp_path / "no_key.npz")
    arrays = dict(np.load(npz_path))
    arrays["walk/qpos"] = arrays["walk/qpos"][:-3]
    np.savez(tmp_path / "short.npz", **arrays)
    with pytest.raises(CheckpointError, match="inconsistent lengths.*qpos \\(47, 36\\)"):
        load_replay(tmp_path / "short.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(CheckpointError, match="cannot read"):
        load_replay(tmp_path / "junk.npz")


def test_forward_kinematics_pelvis_and_feet(replays):
    r = replays["walk"]
    names = r.poses.body_names
    pelvis = names.index("pelvis")
    np.testing.assert_allclose(r.poses.xyz[:, pelvis], r.recording.qpos[:, :3], atol=1e-9)
    np.testing.assert_allclose(r.poses.wxyz[:, pelvis], r.recording.qpos[:, 3:7], atol=1e-9)
    # The soles stand on z = 0; the ankle-roll links sit 0.035 m above them.
    np.testing.assert_allclose(r.poses.sole_pos_w[..., 2].min(axis=1), 0.0, atol=1e-6)
    for foot in ("left_ankle_roll_link", "right_ankle_roll_link"):
        np.testing.assert_allclose(
            r.poses.xyz[:, names.index(foot), 2], -SOLE_OFFSET_B[2], atol=2e-3
        )
    with pytest.raises(CheckpointError, match="qpos must be"):
        forward_kinematics(r.recording.qpos[:, :30])


def _tiny_meshes(faces_per_body: int = 0) -> tuple[BodyMesh, ...]:
    """A small tetrahedron per model body, so the test needs no mesh decimation."""
    v = 0.02 * np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], np.float64)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], np.int64)
    m = policy_replay._model()
    return tuple(BodyMesh(m.body(i).name, v, f, (90, 90, 90)) for i in range(1, m.nbody))


def test_view_frames_command_sets_and_footprints(replays, monkeypatch):
    monkeypatch.setattr(viz.dashboard_robot, "g1_body_meshes", _tiny_meshes)
    server = start_server(0)
    view = None
    try:
        view = PolicyReplayView(server, replays)
        names = scene_node_names(server)
        assert {f"{ROOT}/pelvis_path", f"{ROOT}/footprints_left", f"{ROOT}/ground"} <= names
        assert view.command_set == "walk" and view.num_frames == 50
        assert view.set_frame(10) == 10
        np.testing.assert_allclose(
            view.robot.frames["pelvis"].position, replays["walk"].recording.qpos[10, :3]
        )
        assert view.set_frame(10_000) == 49 and view.set_frame(-5) == 0
        assert view.set_frame("bad") == 0
        fp = view.footprints
        assert fp.pos_w.shape == (2, 3) and list(fp.left) == [True, False]
        np.testing.assert_allclose(fp.pos_w[:, 2], 0.0, atol=1e-3)
        view.set_command_set("0:0:0.2")
        assert view.num_frames == 30 and view.footprints.pos_w.shape[0] == 1
        assert view.set_frame(99) == 29
        with pytest.raises(ConfigError, match="unknown command set"):
            view.set_command_set("nope")
        assert view.command_set == "0:0:0.2"
        view.gui_command.value = "walk"  # the same callback a browser edit runs
        assert view.command_set == "walk" and view.frame == 0
        view.gui_time.value = 0.5
        assert view.frame == 25
        assert view.set_speed(100.0) == 10.0
        view.play()
        assert view.playing and view.gui_play.value
        view.pause()
        assert not view.playing and not view.errors
    finally:
        if view is not None:
            view.close()
        stop_server(server)
