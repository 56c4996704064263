"""torchref: torch-native reference-guided humanoid locomotion and navigation for the Unitree G1.

Sub-modules are imported explicitly (``from torchref.lip import LIP``); importing the package
itself stays cheap and does not import torch, so ``planners`` can share ``torchref.exceptions``.
"""

__version__ = "0.1.0"
