"""sgf: symmetry-guided multi-agent inverse reinforcement learning."""

__version__ = "0.1.0"
