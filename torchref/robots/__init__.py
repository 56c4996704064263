"""Robot models. ``torchref.robots.g1`` is the one place that knows the Unitree G1."""
