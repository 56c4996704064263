#!/usr/bin/env bash
# Unattended GPU training of `ours` with MuJoCo Warp, hard-capped at 9 minutes.
#   bash training/gpu_run.sh --out "$OUT" [--resume ckpt.pt] [--budget-s 480]
# The Python side stops training once its budget (default 480 s) is spent and writes the
# checkpoint, scalars.json and summary.json; `timeout` is the backstop for a hung process.
set -uo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-.venv/bin/python}"
[ -x "$PY" ] || PY=python3
timeout --signal=INT --kill-after=20 540 "$PY" -m training.gpu_run "$@"
