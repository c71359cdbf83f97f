"""Two-robot trash collection (the paper's Sec. 2 and 5.1, Fig. 1): simulator, faces, MAXQ graph.

``TrashWorld`` is the core simulator; ``TrashEnv`` (gymnasium, one robot) and
``TrashParallelEnv`` (PettingZoo parallel, two robots) are its faces; ``trash_hierarchy()``
is the task graph of Figs. 2-3.
"""

from deepmaxq.envs.trash.env import (
    ACTION_NAMES,
    AT_CAN,
    CARRIED_BY_ME,
    CARRIED_BY_OTHER,
    DEFAULT_MAP,
    EAST,
    IN_DUMP,
    NORTH,
    PICK,
    PUT,
    SOUTH,
    WEST,
    TrashWorld,
    transition_model,
)
from deepmaxq.envs.trash.faces import TrashEnv, TrashParallelEnv
from deepmaxq.envs.trash.hierarchy import trash_hierarchy

__all__ = [
    "ACTION_NAMES", "AT_CAN", "CARRIED_BY_ME", "CARRIED_BY_OTHER", "DEFAULT_MAP", "EAST", "IN_DUMP",
    "NORTH", "PICK", "PUT", "SOUTH", "WEST",
    "TrashEnv", "TrashParallelEnv", "TrashWorld", "trash_hierarchy", "transition_model",
]
