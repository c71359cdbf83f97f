"""Baselines that are not MAXQ: deep flat MARL (IQL, VDN) on the AGV task with TorchRL."""

from deepmaxq.baselines.deep_marl import DeepMARLConfig, evaluate, train

__all__ = ["DeepMARLConfig", "evaluate", "train"]
