"""Two firefighters on a street put out two fires: a user's own env, hierarchy and deepmaxq Domain."""

from firefighters.domain import domain
from firefighters.env import FirefightersEnv
from firefighters.hierarchy import firefighters_hierarchy

__all__ = ["FirefightersEnv", "domain", "firefighters_hierarchy"]
