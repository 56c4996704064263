"""Simulation backends behind one interface (:class:`training.backends.base.SimBackend`).

* :mod:`training.backends.mujoco_rollout` -- C MuJoCo batched with ``mujoco.rollout`` (CPU).
* :mod:`training.backends.mujoco_warp` -- MuJoCo Warp (GPU; also warp's CPU device for tests).
* :mod:`torchref.robots.g1_scene` -- the G1 + terrain ``MjModel`` both backends step.
"""
