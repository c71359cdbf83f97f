"""Neural-mode features of the trash-collection hierarchy (``envs/trash/hierarchy.py``).

A robot's observation is ``(cell, status_T1, status_T2)``: ``n_cells`` cells (124 on the
default map), 4 statuses each. Every Q node's key is a factored one-hot of the observation
entries its abstraction keeps, with the cardinalities traced through the abstraction itself
(:func:`~deepmaxq.values.features.traced_one_hot`), on the default map:

==================================  ==================  =====================
Q node / primitive                  key                 one-hot width
==================================  ==================  =====================
Root -> NavT1 | NavT2 | NavDump     (s1, s2)            4 + 4
  (``result_abstraction=False``)    (cell, s1, s2)      124 + 4 + 4
Root -> Pick | Put                  (cell, s1, s2)      124 + 4 + 4
Nav(t) -> North..West               (cell,)             124
V(primitive)                        ()                  1 (a constant input)
==================================  ==================  =====================

At the joint level of the cooperative learner Root's Q nodes add a one-hot of the other
robot's current Root subtask (``""`` before its first, Nav(T1), Nav(T2), Nav(Dump), Pick, Put:
6 more inputs; see :func:`~deepmaxq.values.features.joint_context_encoders`).
"""

from __future__ import annotations

from deepmaxq.envs.trash.env import TrashWorld
from deepmaxq.hierarchy import Hierarchy
from deepmaxq.values.features import FeatureMap, joint_context_encoders, traced_one_hot

N_STATUSES = 4  # at can, carried by me, carried by the other robot, in the Dump


def observation_nvec(world: TrashWorld) -> tuple[int, int, int]:
    """Values of each observation entry: ``(n_cells, 4, 4)``."""
    return (world.n_cells, N_STATUSES, N_STATUSES)


def trash_features(hierarchy: Hierarchy, world: TrashWorld, *, joint_levels: int = 0, n_agents: int = 1) -> FeatureMap:
    """Factored one-hot features for ``hierarchy`` over ``world``'s observations; at the
    ``joint_levels`` the others' subtasks join each Q node's input."""
    context = joint_context_encoders(hierarchy, joint_levels, n_agents - 1) if joint_levels else None
    return traced_one_hot(hierarchy, observation_nvec(world), joint_levels=joint_levels, context=context)
