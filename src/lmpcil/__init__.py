"""lmpcil: MPC-based imitation learning for safe, human-like driving."""

__version__ = "0.1.0"
