"""Console scripts fail in one clear line (exit 2) before building anything, and checkpoints
stay verified and tidy: checksums, stale temporaries, names ``latest()`` did not write."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchref.exceptions import CheckpointError
from training import checkpoint
from training.config import cpu_walk, to_dict

VALID = {"actor_state_dict": {}, "critic_state_dict": {}, "iter": 3}


def _run_main(monkeypatch, capsys, main, argv: list[str]) -> tuple[int, str]:
    monkeypatch.setattr(sys, "argv", argv)
    with pytest.raises(SystemExit) as exc:
        main()
    return exc.value.code, capsys.readouterr().err


def _bad_checkpoints(tmp: Path) -> dict[str, Path]:
    paths = {}
    for name, obj in {"int": 7, "tensor": torch.zeros(2)}.items():
        paths[name] = tmp / f"{name}.pt"
        torch.save(obj, paths[name])
    return paths


TRAIN_CASES = [
    (["--terrain", "nonsense"], "--terrain"),
    (["--device", "nonsense"], "--device"),
    (["--save-interval", "0"], "--save-interval"),
    (["--num-steps-per-env", "0"], "--num-steps-per-env"),
    (["--max-iterations", "-1"], "--max-iterations"),
    (["--num-envs", "0"], "--num-envs"),
    (["--backend", "physx"], "--backend"),
    (["--resume", "missing.pt"], "missing.pt"),
    (["--experiment", "nonsense"], "experiment"),
    (["--set", "env.nonsense=1"], "nonsense"),
]


@pytest.mark.parametrize(("args", "named"), TRAIN_CASES)
def test_train_refuses_bad_arguments_in_one_line(monkeypatch, capsys, tmp_path, args, named):
    from training.train import main

    monkeypatch.chdir(tmp_path)
    code, err = _run_main(monkeypatch, capsys, main, ["torchref-train", *args])
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("torchref-train: error: ")
    assert named in err


@pytest.mark.parametrize("kind", ["int", "tensor"])
def test_train_and_export_refuse_a_checkpoint_that_is_no_dict(monkeypatch, capsys, tmp_path, kind):
    from training.export_cli import main as export_main
    from training.train import main as train_main

    path = str(_bad_checkpoints(tmp_path)[kind])
    code, err = _run_main(monkeypatch, capsys, train_main, ["torchref-train", "--resume", path])
    assert code == 2 and "not a dict" in err and err.count("\n") == 1
    code, err = _run_main(
        monkeypatch, capsys, export_main, ["torchref-export", "--checkpoint", path]
    )
    assert code == 2 and err.startswith("torchref-export: error: ") and "not a dict" in err


def test_eval_and_play_refuse_missing_files(monkeypatch, capsys, tmp_path):
    from training.eval_cli import main as eval_main
    from training.play import main as play_main

    missing = str(tmp_path / "none.onnx")
    code, err = _run_main(monkeypatch, capsys, eval_main, ["torchref-eval", "--policy", missing])
    assert code == 2 and err.startswith("torchref-eval: error: ") and err.count("\n") == 1
    code, err = _run_main(
        monkeypatch, capsys, play_main, ["torchref-play", "--checkpoint", str(tmp_path / "x.pt")]
    )
    assert code == 2 and err.startswith("torchref-play: error: ") and "x.pt" in err


def test_debug_flag_keeps_the_traceback(monkeypatch):
    from torchref.exceptions import ConfigError
    from training.train import main

    monkeypatch.setattr(sys, "argv", ["torchref-train", "--terrain", "nonsense", "--debug"])
    with pytest.raises(ConfigError, match="--terrain"):
        main()


def test_a_fresh_process_exits_2_with_one_line():
    # What the torchref-train console script runs (pyproject's entry point), in its own process:
    # the exit status and stderr a shell sees.
    code = "import sys; from training.train import main; sys.argv[0] = 'torchref-train'; main()"
    p = subprocess.run(
        [sys.executable, "-c", code, "--save-interval", "0"], capture_output=True, text=True
    )
    assert p.returncode == 2
    assert p.stderr.strip().splitlines() == [p.stderr.strip()]
    assert "--save-interval" in p.stderr


def test_resume_refuses_a_checkpoint_whose_networks_do_not_fit():
    from training.train import check_resumable

    cfg = cpu_walk()
    saved = dict(VALID, config=to_dict(cpu_walk()))
    check_resumable(cfg, saved)  # the same recipe fits
    saved["config"]["env"]["actuated_joints"] = "all"
    with pytest.raises(CheckpointError, match="env.actuated_joints"):
        check_resumable(cfg, saved)
    # A checkpoint from before action_offset existed counts as the default pose offset.
    old = dict(VALID, config=to_dict(cpu_walk()))
    del old["config"]["env"]["action_offset"]
    with pytest.raises(CheckpointError, match="env.action_offset = 'default'"):
        check_resumable(cfg, old)


# --- checkpoints ------------------------------------------------------------------------------


def test_a_flipped_byte_fails_the_checksum(tmp_path):
    path = checkpoint.save_atomic(dict(VALID, w=torch.arange(1000.0)), tmp_path / "model_3.pt")
    assert checkpoint.load(path)["iter"] == 3
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="checksum"):
        checkpoint.load(path)


def test_a_checkpoint_without_the_header_still_loads(tmp_path):
    torch.save(VALID, tmp_path / "model_1.pt")  # the format before checksums
    assert checkpoint.load(tmp_path / "model_1.pt")["iter"] == 3


def test_stale_temporaries_go_at_the_next_save(tmp_path):
    stale = tmp_path / f"{checkpoint.TMP_PREFIX}model_50.pt-abc.tmp"
    stale.write_bytes(b"x" * 100)  # what a SIGKILL mid-save leaves
    other = tmp_path / "notes.tmp"
    other.write_text("not ours")
    checkpoint.save_atomic(VALID, tmp_path / "model_100.pt")
    assert not stale.exists() and other.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model_100.pt", "notes.tmp"]


def test_latest_ignores_names_it_did_not_write(tmp_path):
    for name in ("model_2.pt", "model_10.pt", "model_abc.pt", "model_best.pt", "model_3.pt.bak"):
        (tmp_path / name).write_bytes(b"")
    assert checkpoint.latest(tmp_path).name == "model_10.pt"
