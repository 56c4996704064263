"""Domain randomisation: a pool of randomised models plus per-episode draws in torch.

Model-level parameters (ground friction, actuator stiffness and damping, link masses, torso CoM
offset) live in MuJoCo models, so they are drawn once per pool copy
(:func:`randomize_model_pool`) and each env is assigned a random pool member at reset. The
per-episode and per-step draws (encoder offsets, camera intrinsics, pushes) are torch tensors.
"""

from __future__ import annotations

import mujoco
import numpy as np
import torch

from training.config import DomainRandConfig


def ground_pairs(model: mujoco.MjModel) -> np.ndarray:
    """Indices of the contact pairs with the ground (``floor`` or ``terrain``)."""
    ground = {i for i in range(model.ngeom) if model.geom(i).name in ("floor", "terrain")}
    return np.array(
        [i for i in range(model.npair) if {model.pair_geom1[i], model.pair_geom2[i]} & ground],
        dtype=np.int64,
    )


def randomize_model_pool(
    pool: list[mujoco.MjModel], cfg: DomainRandConfig, seed: int = 0
) -> list[dict[str, np.ndarray]]:
    """Randomise every pool member except the first (kept nominal) in place.

    Args:
        pool: Independent model copies (see ``mujoco_rollout.model_pool``).
        cfg: Ranges.
        seed: Seed of the draws.

    Returns:
        The draws per model (``friction``, ``kp_scale``, ``kd_scale``, ``mass_scale``,
        ``com_offset``) for logging and tests.
    """
    rng = np.random.default_rng(seed)
    m0 = pool[0]
    pairs = ground_pairs(m0)
    torso = m0.body("torso_link").id
    nominal = {
        "friction": 1.0 if not len(pairs) else float(m0.pair_friction[pairs[0], 0]),
        "kp_scale": np.ones(m0.nu),
        "kd_scale": np.ones(m0.nu),
        "mass_scale": np.ones(m0.nbody),
        "com_offset": np.zeros(3),
    }
    out = [nominal]
    kp0 = m0.actuator_gainprm[:, 0].copy()
    kd0 = -m0.actuator_biasprm[:, 2].copy()
    mass0, ipos0 = m0.body_mass.copy(), m0.body_ipos.copy()
    for m in pool[1:]:
        if not cfg.enabled:
            out.append(nominal)
            continue
        d = {
            "friction": float(rng.uniform(*cfg.friction)),
            "kp_scale": rng.uniform(*cfg.kp_scale, m.nu),
            "kd_scale": rng.uniform(*cfg.kd_scale, m.nu),
            "mass_scale": rng.uniform(*cfg.mass_scale, m.nbody),
            "com_offset": rng.uniform(-cfg.torso_com_offset_m, cfg.torso_com_offset_m, 3),
        }
        d["mass_scale"][0] = 1.0  # the world body
        m.pair_friction[pairs, 0] = d["friction"]
        m.pair_friction[pairs, 1] = d["friction"]
        kp = kp0 * d["kp_scale"]
        m.actuator_gainprm[:, 0] = kp
        m.actuator_biasprm[:, 1] = -kp
        m.actuator_biasprm[:, 2] = -kd0 * d["kd_scale"]
        m.body_mass[:] = mass0 * d["mass_scale"]
        m.body_inertia[:] = m0.body_inertia * d["mass_scale"][:, None]
        m.body_ipos[:] = ipos0
        m.body_ipos[torso] = ipos0[torso] + d["com_offset"]
        out.append(d)
    return out


def uniform(shape, half_range: float, gen: torch.Generator, device) -> torch.Tensor:
    """Uniform noise in ``[-half_range, half_range]``."""
    return (2.0 * torch.rand(shape, generator=gen, device=device) - 1.0) * half_range


def scale_range(shape, rng: tuple[float, float], gen: torch.Generator, device) -> torch.Tensor:
    """Uniform draws in ``[rng[0], rng[1]]``."""
    return rng[0] + (rng[1] - rng[0]) * torch.rand(shape, generator=gen, device=device)


def push_velocity(
    num_envs: int, cfg: DomainRandConfig, gen: torch.Generator, device
) -> torch.Tensor:
    """Base xy velocity changes of a push. Shape: (B, 2)."""
    return uniform((num_envs, 2), cfg.push_velocity, gen, device)
