"""The one agent contract every deepmaxq agent implements: MAXQ-Q, teams, flat Q.

The experiments layer (drivers, evaluation, checkpoints, resume) talks to agents through
this interface only, so a learner of one's own that implements it runs under every tool.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np


def hashable(obs: Any) -> Any:
    """An observation as a hashable value, once, at the learner's boundary: an ndarray or a
    list becomes a tuple of python scalars (nested lists: nested tuples), a numpy scalar a
    python one; anything else is returned as it is."""
    if isinstance(obs, np.ndarray):
        if obs.ndim == 1:  # the common case, at every step: tolist() already gives python scalars
            return tuple(obs.tolist())
        return obs.item() if obs.ndim == 0 else _tuples(obs.tolist())
    if isinstance(obs, list):
        return _tuples(obs)
    if isinstance(obs, np.generic):
        return obs.item()
    return obs


def _tuples(x: Any) -> Any:
    if isinstance(x, (list, tuple)):
        return tuple(_tuples(v) for v in x)
    return hashable(x)


class Learner(ABC):
    """An agent driven one decision at a time: ``act`` chooses, ``observe`` learns.

    ``training``: True while learning and exploring; False for a greedy agent, whose
    ``act(obs)`` may be called in a plain loop without ``observe``.
    ``polled``: a greedy hierarchical agent re-chooses from the root at every step
    (Dietterich's polled execution; ``eval.polled``); a flat learner chooses at every step
    already, so it has nothing to change. Training always runs subtasks to their end.
    """

    training: bool = True
    polled: bool = False

    @abstractmethod
    def reset(self) -> None:
        """Start of an episode."""

    @abstractmethod
    def act(self, obs: Any, mask: Any = None) -> Any:
        """The action to execute in ``obs``; ``mask`` (optional) marks the legal primitives."""

    @abstractmethod
    def observe(
        self,
        reward: float,
        obs: Any,
        terminated: bool,
        truncated: bool = False,
        *,
        discount: float | None = None,
        events: frozenset = frozenset(),
    ) -> None:
        """The action chosen by ``act`` ended in ``obs`` with ``reward``: learn from it.
        ``discount`` overrides the per-step discount (continuous time: ``exp(-beta tau)``);
        ``events`` are what the action made happen (event-terminated subtasks)."""

    @abstractmethod
    def state_dict(self) -> dict:
        """Learner state as plain python (for checkpoints)."""

    @abstractmethod
    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` returned."""

    @abstractmethod
    def episode_state(self) -> Any:
        """The in-episode state (task stack, pending step), to set aside around an evaluation."""

    @abstractmethod
    def set_episode_state(self, state: Any) -> None:
        """Restore what :meth:`episode_state` returned."""

    def decision_state(self) -> Any:
        """What the agent's next choice depends on besides the observation, hashable (MAXQ: its
        task stack); evaluations count a greedy agent that comes back to the same observation
        in the same decision state as going round in circles."""
        return ()

    def metrics(self) -> dict[str, float]:
        """Scalars to log while training under stable tags (``charts/...``, ``losses/...``)."""
        return {}

    def num_values(self) -> int:
        """Values stored (table entries; 0 for a learner without tables)."""
        return 0
