"""A per-env numpy implementation of the flat reference: the benchmark's baseline and an
independent parity check (the orbit comes from a generic 4 x 4 linear solve of the rotated
step map instead of the closed-form complex solution used by torchref)."""

from __future__ import annotations

import math

import numpy as np


def _rot(a: float) -> np.ndarray:
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def reference_one(cmd, t, stance_left, st_pos, st_yaw, sw_pos, sw_yaw, cfg) -> dict:
    """Reference of a single env; arguments are numpy arrays / floats, cfg a ReferenceConfig."""
    T, z0, w = cfg.T, float(cfg.z0), float(cfg.step_width)
    vx, vy, wz = (min(max(float(c), lo), hi) for c, lo, hi in zip(cmd, cfg.cmd_min, cfg.cmd_max))
    lam = math.sqrt(cfg.g / z0)
    c, s = math.cosh(lam * T), math.sinh(lam * T)
    Ad = np.kron(np.array([[c, s / lam], [lam * s, c]]), np.eye(2))  # state [px, py, vx, vy]
    R = np.kron(np.eye(2), _rot(-wz * T))
    M = R @ Ad
    u1 = np.array([vx * T, vy * T + w])
    u2 = np.array([vx * T, vy * T - w])
    b1 = -R @ np.concatenate([u1, [0.0, 0.0]])
    b2 = -R @ np.concatenate([u2, [0.0, 0.0]])
    x1 = np.linalg.solve(np.eye(4) - M @ M, M @ b1 + b2)
    x2 = M @ x1 + b1
    x0, u = (x2, u2) if stance_left else (x1, u1)
    ch, sh = math.cosh(lam * t), math.sinh(lam * t)
    p = ch * x0[:2] + sh / lam * x0[2:]
    v = lam * sh * x0[:2] + ch * x0[2:]
    Rst = _rot(st_yaw)
    om = 2 * math.pi / T
    amp = cfg.com_amplitude * abs(vx) / cfg.vx_max
    com_h = z0 + amp * (math.sin(om * t + math.pi) - 1)
    com = np.concatenate([st_pos[:2] + Rst @ p, [st_pos[2] + com_h]])
    target = np.concatenate([st_pos[:2] + Rst @ u, [st_pos[2]]])
    sb = t / T
    b = 3 * sb**2 - 2 * sb**3
    tau = 2 * t if t < T / 2 else 2 * (T - t)
    st = tau / T
    lift = cfg.swing_height * (3 * st**2 - 2 * st**3)
    swing = sw_pos + b * (target - sw_pos) + np.array([0.0, 0.0, lift])
    yaw0 = (sw_yaw - st_yaw + math.pi) % (2 * math.pi) - math.pi
    swing_yaw = st_yaw + yaw0 + b * (wz * T - yaw0)
    arm_amp = cfg.arm_amplitude * vx / cfg.vx_max
    arms = [arm_amp * math.sin(om * t + ph) for ph in cfg.arm_phase]
    return {
        "com": com,
        "com_vel_xy": Rst @ v,
        "target": target,
        "swing": swing,
        "swing_yaw": swing_yaw,
        "arms": np.array(arms),
    }


def reference_loop(cmd, t, stance_left, st_pos, st_yaw, sw_pos, sw_yaw, cfg) -> list[dict]:
    """The per-env Python loop the benchmark compares against."""
    return [
        reference_one(cmd[i], t[i], stance_left[i], st_pos[i], st_yaw[i], sw_pos[i], sw_yaw[i], cfg)
        for i in range(len(t))
    ]
