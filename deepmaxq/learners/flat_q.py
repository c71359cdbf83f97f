"""Flat Q-learning over primitive actions: the baseline without a hierarchy.

``Q(s,a) <- (1-alpha) Q(s,a) + alpha [r + g max_a' Q(s',a')]`` with ``g = gamma`` per step,
or ``exp(-beta tau)`` in continuous time (SMDP Q-learning), and 0 after a terminal state.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from deepmaxq.learners.base import Learner, hashable
from deepmaxq.learners.maxq import EpsilonSchedule
from deepmaxq.values.keys import pack, unpack


class FlatQ(Learner):
    """Tabular Q-learning with the same act/observe interface as :class:`MaxQQ`.

    ``actions``: the primitive actions; ``Q`` is a dict from state to a list of values, so the
    values stored are ``len(actions)`` per visited state.
    """

    def __init__(
        self,
        actions: Sequence[Any],
        *,
        alpha: float = 0.25,
        gamma: float = 1.0,
        epsilon: EpsilonSchedule | None = None,
        rng: np.random.Generator | None = None,
        init: float = 0.0,
    ):
        self.actions = list(actions)
        self.alpha = float(alpha)
        self.gamma = float(gamma)
        self.epsilon = epsilon or EpsilonSchedule()
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.init = float(init)
        self.Q: dict[Any, list[float]] = {}
        self.training = True
        self.decisions = 0
        self._last = None

    def reset(self) -> None:
        """Start of an episode: forget the pending (state, action)."""
        self._last = None

    def current_subtask(self, depth: int) -> None:
        """A flat learner runs no subtask (the same query a MAXQ learner answers)."""
        return None

    def episode_state(self):
        """The pending (state, action), to set aside around an evaluation."""
        return self._last

    def set_episode_state(self, state) -> None:
        """Restore what :meth:`episode_state` returned."""
        self._last = state

    def _row(self, s) -> list[float]:
        row = self.Q.get(s)
        if row is None:
            row = self.Q[s] = [self.init] * len(self.actions)
        return row

    def act(self, obs, mask=None) -> Any:
        """Epsilon-greedy (greedy when not training); ``mask`` marks the legal actions.
        ``obs`` may be an ndarray or a list (made a tuple here)."""
        obs = hashable(obs)
        # greedy evaluation reads without growing the table (an unseen state is all init)
        row = self._row(obs) if self.training else self.Q.get(obs) or [self.init] * len(self.actions)
        legal = range(len(row)) if mask is None else [i for i in range(len(row)) if mask[i]]
        if self.training:
            eps = self.epsilon(self.decisions)
            self.decisions += 1
            if eps > 0.0 and self.rng.random() < eps:
                i = legal[int(self.rng.integers(len(legal)))]
                self._last = (obs, i)
                return self.actions[i]
        i = max(legal, key=row.__getitem__)
        self._last = (obs, i)
        return self.actions[i]

    def observe(self, reward: float, obs, terminated: bool, truncated: bool = False, *, discount=None, events=()) -> None:
        """The action chosen by ``act`` ended in ``obs`` with ``reward``: one Q-learning update (none when not training)."""
        if self._last is None:
            raise RuntimeError("observe() called without a preceding act()")
        s, i = self._last
        self._last = None
        if not self.training:
            return
        obs = hashable(obs)
        g = self.gamma if discount is None else float(discount)
        reward = float(reward)  # numpy scalars would not load with weights_only=True
        target = reward if terminated else reward + g * max(self._row(obs))
        row = self._row(s)
        row[i] = (1.0 - self.alpha) * row[i] + self.alpha * target

    def value(self, state) -> float:
        """``max_a Q(state, a)`` (the init for an unseen state)."""
        return max(self.Q.get(state) or [self.init])

    def num_values(self) -> int:
        """Values stored: one per action of every visited state."""
        return len(self.Q) * len(self.actions)

    def state_dict(self) -> dict:
        """The table, decision counter and generator state, as plain python (for checkpoints)."""
        return {
            "Q": pack(self.Q),
            "decisions": self.decisions,
            "rng": self.rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` returned."""
        self.Q = unpack(state["Q"])
        self.decisions = int(state["decisions"])
        if state.get("rng") is not None:
            self.rng.bit_generator.state = state["rng"]
