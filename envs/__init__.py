"""Environments (installed as ``deepmaxq.envs``): simulators with gymnasium / PettingZoo faces, no learning code."""
