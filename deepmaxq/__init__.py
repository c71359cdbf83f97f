"""deepmaxq: hierarchical multi-agent reinforcement learning with the MAXQ value-function decomposition."""

__version__ = "0.1.0"
