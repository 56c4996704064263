"""``torch.compile`` for torchref's batched functions, with the settings that pay off here.

The reference, consistency, kinematics and CLF functions are written as plain tensor code that
``torch.compile`` traces into one graph each (no graph breaks, static shapes). Compiling pays
where per-op dispatch dominates: small and medium batches on the CPU, and every batch on CUDA
(Triton kernels instead of hundreds of launches). Usage::

    from torchref.compiling import compiled
    fast_reference = compiled(flat_reference, device="cpu", batch=4096)
    ref = fast_reference(cmd, gait, cfg)  # first call compiles (seconds to a minute)
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

import torch

SINGLE_THREAD_BATCH = 1024
"""Up to this batch size CPU kernels are generated single-threaded."""


def compiled(
    fn: Callable, *, device: torch.device | str, batch: int, enabled: bool = True
) -> Callable:
    """``torch.compile(fn)`` with static shapes (eager ``fn`` when not ``enabled``).

    On the CPU the graph's wrapper is C++ (``cpp_wrapper``: a Python wrapper spends about 1 ms
    per call allocating the buffers of a 1000-op graph, as much as its kernels), and up to
    ``SINGLE_THREAD_BATCH`` the kernels run on one thread (waking OpenMP workers for kernels of
    a few microseconds costs more than it saves: 1.7 vs 2.8 ms for the env step at 64 envs).

    A compiler that cannot run here (no C++ compiler, an unsupported device) warns once and
    leaves the eager function in place: same results, only slower. Errors of ``fn`` itself
    (bad shapes, ...) propagate unchanged.

    Args:
        fn: The function to compile.
        device: Device of its tensors.
        batch: Batch size it will see (selects the CPU threading).
        enabled: False returns ``fn`` itself.
    """
    if not enabled:
        return fn
    options = {}
    if torch.device(device).type == "cpu":
        options["cpp_wrapper"] = True
        if batch <= SINGLE_THREAD_BATCH:
            options["cpp.threads"] = 1
    graph = torch.compile(fn, dynamic=False, options=options)
    use_graph = [True]

    def call(*args, **kwargs):
        if use_graph[0]:
            try:
                return graph(*args, **kwargs)
            except torch._dynamo.exc.BackendCompilerFailed as e:  # the compiler, not fn
                use_graph[0] = False
                name = getattr(fn, "__name__", repr(fn))
                warnings.warn(f"torch.compile failed, running {name} eagerly: {e}", stacklevel=2)
        return fn(*args, **kwargs)

    return call
