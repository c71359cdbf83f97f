"""The multi-AGV scheduling task of the paper (Secs. 4, 5.2): simulator, faces, hierarchy, rules, bound.

See ``envs/agv/README.md``. The PettingZoo / gymnasium faces are imported on first use.
"""

from deepmaxq.envs.agv.bound import capacity_bound, capacity_bound_details
from deepmaxq.envs.agv.config import AGVConfig
from deepmaxq.envs.agv.hierarchy import agv_hierarchy
from deepmaxq.envs.agv.layout import LAYOUT, PAPER_MAP, get_layout, loop_layout, loop_map, parse_map
from deepmaxq.envs.agv.rules import RULES, RuleDriver, evaluate_rule
from deepmaxq.envs.agv.sim import ACTION_NAMES, N_ACTIONS, AGVSim, Decision, goto

__all__ = [
    "ACTION_NAMES",
    "AGVAECEnv",
    "AGVConfig",
    "AGVGymEnv",
    "AGVSim",
    "Decision",
    "LAYOUT",
    "PAPER_MAP",
    "N_ACTIONS",
    "RULES",
    "RuleDriver",
    "agv_hierarchy",
    "capacity_bound",
    "capacity_bound_details",
    "evaluate_rule",
    "get_layout",
    "goto",
    "loop_layout",
    "loop_map",
    "parse_map",
]


def __getattr__(name):
    if name in ("AGVAECEnv", "AGVGymEnv"):
        from deepmaxq.envs.agv import faces

        return getattr(faces, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
