"""Training: batched MuJoCo G1 environment for rsl-rl PPO, the paper's networks, export, CLIs.

Import sub-modules explicitly, e.g. ``from training.config import ours``.
"""
