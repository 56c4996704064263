"""The compiled step program (``EnvConfig.compile``) against the eager one: same observations,
rewards, terminations and resets, step by step; and the eager fallback when the compiler fails.

One compile of the four step graphs for a 3-env terrain-consistent env (about a minute on a
fresh 2-core machine; inductor caches it on disk after)."""

from __future__ import annotations

import pytest
import torch

from tests.test_env import small_cfg
from torchref.compiling import compiled
from training.env import G1Env

pytestmark = pytest.mark.slow


def _env(compile_graphs: bool) -> G1Env:
    cfg = small_cfg("curriculum", num_envs=3)
    cfg.terrain.columns = ("stairs_up", "stones", "rough")
    cfg.compile = compile_graphs
    return G1Env(cfg)


def _fell(env: G1Env, i: int) -> None:
    """Lay env ``i`` on its side, 0.15 m up: it terminates at the next step."""
    qpos = env.backend.qpos[i : i + 1].clone()
    qpos[0, 2] = 0.15
    qpos[0, 3:7] = torch.tensor([0.7071068, 0.7071068, 0.0, 0.0], dtype=qpos.dtype)
    env.backend.set_state(torch.tensor([i]), qpos, env.backend.qvel[i : i + 1].clone())


def test_compiled_step_matches_eager_including_resets():
    eager, graph = _env(False), _env(True)
    g = torch.Generator().manual_seed(0)
    for step in range(8):
        if step == 5:
            _fell(eager, 1)
            _fell(graph, 1)
        a = 0.5 * torch.randn(3, 29, generator=g)
        oe, re, de, ee = eager.step(a)
        og, rg, dg, eg = graph.step(a)
        assert torch.equal(de, dg) and torch.equal(ee["time_outs"], eg["time_outs"]), step
        # float32 reassociation by the fused kernels: ~1e-6 relative.
        assert torch.allclose(re, rg, rtol=1e-4, atol=1e-5), step
        for key in ("policy", "critic"):
            assert torch.allclose(oe[key], og[key], rtol=1e-4, atol=1e-4), (step, key)
        assert torch.allclose(eager.backend.qpos, graph.backend.qpos, atol=1e-5), step
        if step == 5:
            assert de.tolist() == [False, True, False]  # the fallen env restarted alone
            assert eager.episode_length_buf[1] == 0 and graph.episode_length_buf[1] == 0
    for k in ("/clf/pelvis_V", "/tracking/pelvis_m"):
        assert torch.allclose(ee["log"][k], eg["log"][k], rtol=1e-4, atol=1e-6)
    eager.close()
    graph.close()


def test_compiler_failure_falls_back_to_eager(monkeypatch):
    def broken_compile(fn, **kwargs):
        def raise_(*args, **kw):
            err = RuntimeError("no C++ compiler")
            raise torch._dynamo.exc.BackendCompilerFailed(lambda *a: None, err, None)

        return raise_

    monkeypatch.setattr(torch, "compile", broken_compile)
    fn = compiled(lambda x: 2 * x, device="cpu", batch=4)
    with pytest.warns(UserWarning, match="torch.compile failed"):
        assert fn(torch.ones(2)).tolist() == [2.0, 2.0]
    assert fn(torch.ones(1)).tolist() == [2.0]  # no second attempt, no second warning
    # Errors of the function itself are not swallowed.
    monkeypatch.setattr(torch, "compile", lambda fn, **kw: fn)
    bad = compiled(lambda x: x.view(3), device="cpu", batch=4)
    with pytest.raises(RuntimeError):
        bad(torch.ones(2))
