"""Neural-mode features of the AGV hierarchy (``envs/agv/hierarchy.py``).

An AGV's observation (``envs/agv/sim.py``) has ``obs_nvec(config)`` values per entry:
location (the layout's cells, 103 on the paper's map), load (2M + 1: empty, part 1..M,
assembly 1..M; 9 with the paper's M = 4), input-buffer occupancy 1..M and output-buffer
contents 1..M (``buffer_capacity + 1`` each), warehouse bits 1..M (2 each). Every Q node's key is a factored one-hot of the entries its abstraction
keeps; the cardinalities are *traced* through the hierarchy's own abstraction functions
(:func:`~deepmaxq.values.features.traced_one_hot`), never written down here, so they follow
the layout, the buffer capacity and any change of an abstraction. With the abstractions of
the hierarchy's docstring and capacity 3:

==========================  ===============================================  ==============
Q node / primitive          key                                              one-hot width
==========================  ===============================================  ==============
Root -> DMi                 location, load, input occupancy i, warehouse i   103+9+4+2
Root -> DAi                 location, load, output contents i                103+9+4
Root -> Wait                location, load                                   103+9
DMi, DAi -> children        location, load                                   103+9
Nav(t) -> Forward, Branch   location                                         103
V(primitive)                location, load                                   103+9
==========================  ===============================================  ==============

At the joint level(s) of the cooperative learner Root's Q nodes add, for each of the other
``n_agvs - 1`` AGVs, a one-hot of its current Root subtask (``""``, DM1..DMM, DA1..DAM,
Wait: 2M + 2 values each, 10 on the paper's factory; :func:`~deepmaxq.values.features.joint_context_encoders`).
"""

from __future__ import annotations

from deepmaxq.envs.agv.config import AGVConfig
from deepmaxq.envs.agv.sim import obs_nvec
from deepmaxq.hierarchy import Hierarchy
from deepmaxq.values.features import FeatureMap, joint_context_encoders, traced_one_hot


def agv_features(hierarchy: Hierarchy, config: AGVConfig, *, joint_levels: int = 0) -> FeatureMap:
    """Factored one-hot features for ``hierarchy`` over ``config``'s observations; at the
    ``joint_levels`` the other AGVs' subtasks join each Q node's input."""
    context = joint_context_encoders(hierarchy, joint_levels, config.n_agvs - 1) if joint_levels else None
    return traced_one_hot(hierarchy, obs_nvec(config), joint_levels=joint_levels, context=context)
