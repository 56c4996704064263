"""Flat LIP reference: median ms per call for B in {1, 64, 4096} vs a per-env numpy loop."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import device_name, emit, median_seconds  # noqa: E402
from numpy_reference import reference_loop  # noqa: E402

from torchref.compiling import compiled  # noqa: E402
from torchref.gait import GaitState  # noqa: E402
from torchref.reference import ReferenceConfig, flat_reference  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    sync = torch.cuda.synchronize if device.type == "cuda" else None
    cfg = ReferenceConfig()
    gen = torch.Generator().manual_seed(0)
    for B in (1, 64, 4096):
        lo, hi = torch.tensor(cfg.cmd_min), torch.tensor(cfg.cmd_max)
        cmd = (lo + (hi - lo) * torch.rand(B, 3, generator=gen)).to(device)
        phase = (torch.rand(B, generator=gen) * cfg.T).to(device)
        gait = GaitState.standing(B, cfg, phase_time=phase, device=device)
        ours = median_seconds(
            lambda cmd=cmd, gait=gait: flat_reference(cmd, gait, cfg), repeats=50, sync=sync
        )
        args_np = [
            x.cpu().numpy()
            for x in (
                cmd,
                gait.phase_time,
                gait.stance_left,
                gait.stance_pos_w,
                gait.stance_yaw_w,
                gait.swing_start_pos_w,
                gait.swing_start_yaw_w,
            )
        ]
        n_loop = min(B, 256)  # time a slice of the loop and scale: it is linear in B
        sliced = [a[:n_loop] for a in args_np]
        base = median_seconds(
            lambda sliced=sliced: reference_loop(*sliced, cfg), repeats=3, warmup=1
        )
        base *= B / n_loop
        emit(
            f"reference_flat_B{B}",
            ours * 1e3,
            "ms",
            "numpy per-env loop",
            base * 1e3,
            base / ours,
            device_name(device),
            num_envs=B,
        )
        # The same function through torch.compile (fused kernels), vs eager in the same run.
        fast = compiled(flat_reference, device=device, batch=B)
        t_c = median_seconds(
            lambda c=cmd, g=gait, f=fast: f(c, g, cfg), repeats=50, warmup=3, sync=sync
        )
        emit(f"reference_flat_B{B}_compiled", t_c * 1e3, "ms", f"reference_flat_B{B} eager",
             ours * 1e3, ours / t_c, device_name(device), num_envs=B)  # fmt: skip


if __name__ == "__main__":
    main()
