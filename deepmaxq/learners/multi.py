"""Multi-agent MAXQ: a team of MAXQ-Q learners sharing one hierarchy (the paper's Sec. 3).

* ``coop`` — cooperative multi-agent MAXQ. At the joint levels (stack depth < ``joint_levels``;
  1 = the children of Root) agent j's completion function is over joint subtasks,
  ``C^j(i, s, a^j, a^-j)``: its Q-node key is its own abstracted state plus the subtasks
  ``a^-j`` the other agents run at that level (Eq. 2). Agents tell each other only which
  joint-level subtask they start; nothing of their primitives, states or locations. The
  SMDP update of a joint completion value keys the start state with the others' subtasks at
  the start and bootstraps from the others' subtasks at the end (``MaxQQ.observe``).
* ``selfish`` — the same hierarchy and learner, no knowledge of the others at all.

Either kind runs tabular members (:class:`MaxQQ`) or neural ones
(:class:`~deepmaxq.learners.neural_maxq.NeuralMaxQ`, ``mode="neural"``): at the joint levels
a neural member's Q-node input adds the others' subtasks (its feature map's ``Joint``
encoders: a one-hot per other agent, or with ``joint_context="counts"`` one count per
subtask), the same context the tabular member keys its tables with.

Choice the paper leaves open: what ``a^-k`` is while agent k is between two subtasks (it has
ended one and not yet chosen the next, e.g. when several agents decide at the same instant
and are served in index order). We use the subtask k *last started* at that level, and a
marker ``""`` only before k's first choice: k's last subtask is the best summary of k's
situation that costs no extra message.
"""

from __future__ import annotations

from bisect import bisect_left, insort
from functools import partial
from typing import Any, Mapping, Sequence

import numpy as np

from deepmaxq.errors import ConfigError
from deepmaxq.hierarchy import Hierarchy
from deepmaxq.learners.base import Learner
from deepmaxq.learners.maxq import EpsilonSchedule, MaxQQ
from deepmaxq.values.keys import pack_counts, unpack
from deepmaxq.values.features import FeatureMap, check_joint_features, subtask_vocab
from deepmaxq.values.tabular import TabularValues

KINDS = ("coop", "selfish")
JOINT_CONTEXTS = ("multiset", "ordered", "same", "counts")


def same_subtask(child: str, others: tuple) -> int:
    """``joint_context="same"``: how many of the others run ``child`` itself."""
    return others.count(child)


class Board:
    """What a team's agents have told each other, the paper's one message: the subtask each last
    started at each joint level ("" before its first). An agent's context (``joint_context``) is
    the team's entries without its own, kept as what that context reads (the entries in agent
    order; the sorted multiset; or the per-subtask counts) and updated at each start: building it
    at every act and observe copies one list instead of reading all n agents, which made a
    step's cost grow with the fleet."""

    def __init__(self, n_agents: int, joint_context: str, vocabs: Sequence[Sequence[str]]):
        self.kind = joint_context
        self.entry = [[""] * n_agents for _ in vocabs]  # [depth][agent]
        self.sorted = [[""] * n_agents for _ in vocabs]
        self.index = [{name: i for i, name in enumerate(v)} for v in vocabs]
        self.counts = [[0] * len(v) for v in vocabs]  # [depth][subtask]: how many agents run it

    def tell(self, j: int, depth: int, subtask: str | None) -> None:
        """Agent j started ``subtask`` at joint depth ``depth`` (None: it reset)."""
        new, old = subtask or "", self.entry[depth][j]
        if new == old:
            return
        self.entry[depth][j] = new
        if self.kind == "counts":
            counts, index = self.counts[depth], self.index[depth]
            if old:
                counts[index[old]] -= 1
            if new:
                counts[index[new]] += 1
        elif self.kind != "ordered":  # multiset, same: the sorted entries
            names = self.sorted[depth]
            del names[bisect_left(names, old)]
            insort(names, new)

    def canonical(self, depth: int, others) -> tuple:
        """A context as a user gives it to ``value`` / ``completion``, checked and in this board's
        form: the other agents' subtasks (None or "": nothing yet; sorted unless ``ordered``),
        or for ``counts`` one count per subtask. ValueError, saying the form, otherwise."""
        n, vocab = len(self.entry[depth]) - 1, self.index[depth]
        others = tuple(others)
        if self.kind == "counts":
            if len(others) != len(vocab) or not all(isinstance(c, int) and c >= 0 for c in others) or sum(others) > n:
                raise ValueError(f"a counts context at joint depth {depth} is one count per subtask ({', '.join(vocab)}), "
                                 f"at most {n} in all; got {others!r}")
            return others
        names = tuple("" if x is None else x for x in others)
        if len(names) != n or any(x and x not in vocab for x in names):
            raise ValueError(f"the context at joint depth {depth} names the subtask each of the {n} other agents runs "
                             f"(one of {', '.join(vocab)}; None: nothing yet); got {others!r}")
        return names if self.kind == "ordered" else tuple(sorted(names))

    def example(self, depth: int) -> tuple:
        """A context at ``depth`` in this board's form, for the errors: one other agent running the
        first subtask, the rest nothing yet (counts: that subtask counted once)."""
        vocab = sorted(self.index[depth], key=self.index[depth].get)
        if self.kind == "counts":
            return (1,) + (0,) * (len(vocab) - 1)
        return (vocab[0],) + (None,) * (len(self.entry[depth]) - 2)

    def context(self, j: int, depth: int) -> tuple:
        """Agent j's view of the others at ``depth``: their subtasks in agent order
        (``ordered``), as a sorted tuple (``multiset``, ``same``), or counted per subtask
        (``counts``; an agent that started nothing is not counted)."""
        own = self.entry[depth][j]
        if self.kind == "counts":
            counts = self.counts[depth]
            if not own:
                return tuple(counts)
            counts = counts.copy()
            counts[self.index[depth][own]] -= 1
            return tuple(counts)
        if self.kind == "ordered":
            entry = self.entry[depth]
            return tuple(entry[:j] + entry[j + 1:])
        names = self.sorted[depth]
        i = bisect_left(names, own)
        return tuple(names[:i] + names[i + 1:])


def _every_agent(name: str, doc: str) -> property:
    """A team flag read from its first agent and set on every agent."""

    def get(team) -> bool:
        return getattr(team.agents[0], name)

    def set_(team, flag: bool) -> None:
        for a in team.agents:
            setattr(a, name, flag)

    get.__doc__ = doc
    return property(get, set_, doc=doc)


class Team(Learner):
    """Learners acting side by side (any :class:`~deepmaxq.learners.base.Learner`).

    With ``shared=True`` every agent holds the same value tables (tabular: one
    :class:`TabularValues`; neural: one backend -- networks, optimiser, replay): the state
    dict keeps them once, and the values are counted once.
    """

    def __init__(self, agents: Sequence, shared: bool = False):
        if not agents:
            raise ValueError("a team needs at least one agent")
        self.agents = list(agents)
        self.share_tables = shared

    # -------------------------------------------------------------- team-wide views
    def act(self, observations: Sequence | Mapping, mask: Sequence | Mapping | None = None) -> list | dict:
        """One action per agent, each from its own observation (and mask). ``observations``
        may be a list in agent order, or a PettingZoo dict ``{agent: obs}`` in agent order:
        then the actions come back as a dict with the same keys, ready for ``env.step``."""
        n = len(self.agents)
        if isinstance(observations, Mapping):
            names = list(observations)
            return dict(zip(names, self.act(list(observations.values()), mask)))
        observations = _per_agent(observations, n, "observation")
        masks = [None] * n if mask is None else _per_agent(mask, n, "mask")
        return [a.act(o, m) for a, o, m in zip(self.agents, observations, masks)]

    def observe(self, reward, observations: Sequence | Mapping, terminated, truncated=False, *, discount=None,
                events=None) -> None:
        """Every agent learns from its reward, next observation and events. ``reward``,
        ``terminated``, ``truncated`` and ``discount`` are one value for the whole team (a
        team reward) or one per agent (a list in agent order, or a PettingZoo dict as
        ``step`` returns them); ``events`` one set per agent."""
        n = len(self.agents)
        observations = _per_agent(observations, n, "observation")
        reward, terminated, truncated, discount = (_per_agent(x, n) for x in (reward, terminated, truncated, discount))
        for k, (a, o) in enumerate(zip(self.agents, observations)):
            a.observe(reward[k], o, terminated[k], truncated[k], discount=discount[k],
                      events=events[k] if events else frozenset())

    training = _every_agent("training", "Whether the agents learn and explore (set it to switch every agent).")
    polled = _every_agent("polled", "Whether the greedy agents run polled (set it to switch every agent; ``Learner``).")

    def reset(self) -> None:
        """Start of an episode for every agent."""
        for a in self.agents:
            a.reset()

    def decision_state(self) -> tuple:
        """Every agent's decision state."""
        return tuple(a.decision_state() for a in self.agents)

    def subtasks(self, depth: int = 0) -> list[str | None]:
        """The subtask each agent runs below ``depth`` now."""
        return [a.current_subtask(depth) for a in self.agents]

    def metrics(self) -> dict[str, float]:
        """Neural members' scalars, each tag suffixed ``/agent<k>`` (``losses/Root/agent0``),
        plus the team's ``charts/updates_per_s`` (all members' gradient steps per second of
        their training time). Empty for tabular members."""
        out: dict[str, float] = {}
        grad_steps = train_time = 0.0
        for k, a in enumerate(self.agents):
            m = a.metrics()
            if not m:
                continue
            out.update({f"{tag}/agent{k}": v for tag, v in m.items()})
            grad_steps += a.grad_steps
            train_time += a.train_time
        if out:
            out["charts/updates_per_s"] = grad_steps / train_time if train_time > 0 else 0.0
        return out

    def num_values(self) -> int:
        """Values stored by the team (shared tables counted once)."""
        if self.share_tables:
            return self.agents[0].num_values()
        return sum(a.num_values() for a in self.agents)

    def episode_state(self) -> list:
        """Every agent's in-episode state, to set aside around an evaluation."""
        return [a.episode_state() for a in self.agents]

    def set_episode_state(self, states: Sequence) -> None:
        """Restore what :meth:`episode_state` returned."""
        for a, s in zip(self.agents, states):
            a.set_episode_state(s)

    def _one_backend(self) -> bool:
        """The agents share one value backend (neural shared networks), not only tables."""
        b = getattr(self.agents[0], "backend", None)
        return self.share_tables and all(getattr(a, "backend", None) is b for a in self.agents)

    def state_dict(self) -> dict:
        """Every agent's learner state (shared tables once), for checkpoints."""
        if self._one_backend():
            return {"backend": self.agents[0].backend.state_dict(), "machines": [a.machine_state() for a in self.agents]}
        if self.share_tables:  # each agent's own part only: packing the shared tables once per agent cost n x
            own = [{"leaf_counts": pack_counts(a.leaf_counts), "rng": a.rng.bit_generator.state} for a in self.agents]
            return {"shared": self.agents[0].state_dict(), "decisions": [a.decisions for a in self.agents], "own": own}
        return {"agents": [a.state_dict() for a in self.agents]}

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` returned."""
        if self._one_backend():
            self.agents[0].backend.load_state_dict(state["backend"])
            for a, m in zip(self.agents, state["machines"]):
                a.load_machine_state(m)
            return
        if self.share_tables:
            self.agents[0].load_state_dict(state["shared"])
            for k, (a, d) in enumerate(zip(self.agents, state["decisions"])):
                a.values = self.agents[0].values
                if "own" in state:  # each agent's counters, leaf counts and generator
                    own = state["own"][k]
                    a.leaf_counts = [unpack(c) for c in own["leaf_counts"]]
                    if own.get("rng") is not None:
                        a.rng.bit_generator.state = own["rng"]
                a.decisions = list(d)
            return
        for a, s in zip(self.agents, state["agents"]):
            a.load_state_dict(s)


def _per_agent(x: Any, n: int, what: str | None = None) -> list:
    """A team-wide value repeated for each of ``n`` agents; a per-agent list, tuple, array or
    PettingZoo dict (in agent order) as a list. ``what`` names a value that must be per agent."""
    if isinstance(x, Mapping):
        x = list(x.values())
    if isinstance(x, (list, tuple)) or (isinstance(x, np.ndarray) and (what is not None or x.ndim > 0)):
        if len(x) != n:  # a PettingZoo env whose agents leave before the episode ends is one cause
            raise ValueError(f"expected one {what or 'value'} per agent ({n}, in agent order), got {len(x)}")
        return list(x)
    if what is not None:
        raise ValueError(f"expected one {what} per agent ({n}): a list in agent order or a dict, got {type(x).__name__}")
    return [x] * n


def refuse_tabular_only(**options) -> None:
    """ConfigError for the first tabular-only learner option (``learner.<name>``) that is set."""
    for key, value in options.items():
        if value is not None:
            raise ConfigError(f"config key 'learner.{key}': it is for the tabular mode only")


def joint_levels_problem(hierarchy: Hierarchy, levels: int) -> str | None:
    """What is wrong with ``levels`` joint levels on ``hierarchy``, or None. Agents exchange
    subtasks, never primitives: every joint level must have a composite subtask among its children."""
    if isinstance(levels, bool) or not isinstance(levels, (int, np.integer)) or levels < 0:
        return "the number of joint levels is an int >= 0"
    for d in range(levels):
        tasks = [n for n in hierarchy.composites if hierarchy.depth[n.id] == d]
        if not any(not hierarchy.nodes[c].primitive for n in tasks for slot in n.slots for c in hierarchy.slot_nodes(slot)):
            return f"{levels} is too many: level {d + 1} holds only primitive actions, which agents never tell each other"
    return None


def maxq_team(
    hierarchy: Hierarchy,
    n_agents: int,
    *,
    kind: str = "coop",
    joint_levels: int = 1,
    share_tables: bool = False,
    alpha: float = 0.25,
    gamma: float = 1.0,
    epsilon: EpsilonSchedule | None = None,
    rng: np.random.Generator | None = None,
    init: float = 0.0,
    init_tilde: float | str | None = None,
    root_average: float | None = None,
    episode_end: str = "interrupt",
    all_goals: bool | None = None,
    cache_keys: bool = True,
    joint_context: str = "multiset",
    joint_init: str | None = None,
    joint_residual: bool = False,
    leaf_alpha: str | None = None,
    planning: int = 0,
    mode: str = "tabular",
    features=None,
    neural=None,
    seed: int = 0,
) -> Team:
    """``n_agents`` MAXQ-Q learners over one hierarchy: ``coop`` (joint levels) or ``selfish``.

    Each agent draws its exploration from its own generator spawned from ``rng``.
    ``joint_context``: ``"ordered"`` keys C^j by the others' subtasks in agent order, as the
    paper writes Eq. 2; ``"multiset"`` by the sorted tuple. For homogeneous agents whose
    observations never name the others, which agent runs which subtask carries nothing the
    multiset does not, and the table over contexts shrinks (4 AGVs, 9 top-level subtasks:
    from 9^3 = 729 contexts to 165). ``"same"`` keys the Q node of subtask a
    by how many others run a itself (0 .. n-1): a state abstraction of a^-j that keeps the
    interaction the joint values exist for -- two agents after the same part, assembly or
    can -- and pools every context that agrees on it (165 contexts -> 4).
    ``joint_init`` (tabular): ``"marginal"`` (None: the default) or ``"init"`` (the paper's
    tables): what a joint entry never updated holds (see ``MaxQQ``). ``joint_residual``
    (tabular, coop): the joint completions also learn what a child earns in the others' context
    (see ``MaxQQ``). A hierarchy with claims (``Child(claim=Claim(...))``): the coop team's
    members respect each other's (``MaxQQ.claimants``); selfish ones know nothing of the others,
    their claims included.

    ``mode="neural"``: members are :class:`~deepmaxq.learners.neural_maxq.NeuralMaxQ` over
    ``features`` (a :class:`~deepmaxq.values.features.FeatureMap` whose joint-level encoders
    take the context, e.g. ``deepmaxq.envs.trash.features.trash_features``) with the
    ``neural`` config (a ``NeuralConfig`` or its dict); member j's torch generator is seeded
    from ``(seed, j)``. ``leaf_alpha`` is tabular only (a network regresses V(a, s) on the
    rewards, which is a mean already); ``init_tilde``, ``root_average`` and ``planning`` (each
    member's own model of its moves, see ``MaxQQ``) are tabular only. ``share_tables`` in neural mode: every agent
    reads and trains agent 0's backend -- one set of networks, one optimiser, one replay
    buffer that all agents write (each gradient step draws from the pooled experience, as
    parameter-sharing DQN does; one draw per step, not one per agent) -- seeded as member 0.
    ``all_goals``: None for the mode's default (on for tabular members, off for neural ones).
    """
    if not isinstance(hierarchy, Hierarchy):
        raise ValueError(f"maxq_team: hierarchy must be a deepmaxq Hierarchy, got {type(hierarchy).__name__}")
    if isinstance(n_agents, bool) or not isinstance(n_agents, (int, np.integer)):
        raise ValueError(f"maxq_team: n_agents must be an int, got {type(n_agents).__name__}")
    if n_agents < 1:
        raise ValueError(f"maxq_team: a team needs at least one agent (n_agents={n_agents})")
    if joint_context not in JOINT_CONTEXTS:
        raise ValueError(f"joint_context must be one of {JOINT_CONTEXTS}, got {joint_context!r}")
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    if kind == "coop" and n_agents == 1:
        raise ValueError("maxq_team: coop needs at least 2 agents (one agent: MaxQQ, or kind='selfish')")
    if kind == "coop" and (problem := joint_levels_problem(hierarchy, joint_levels)):
        raise ValueError(f"maxq_team: joint_levels={joint_levels!r}: {problem}")
    if mode not in ("tabular", "neural"):
        raise ValueError(f"mode must be 'tabular' or 'neural', got {mode!r}")
    if mode == "neural":
        refuse_tabular_only(init_tilde=init_tilde, root_average=root_average, planning=planning or None,
                            joint_init=joint_init, joint_residual=joint_residual or None)
    levels = joint_levels if kind == "coop" else 0
    if mode == "neural" and isinstance(features, FeatureMap):
        check_joint_features(hierarchy, features, levels, joint_context)
    rngs = (rng if rng is not None else np.random.default_rng(0)).spawn(n_agents)
    joint_init = joint_init or "marginal"
    shared = TabularValues(hierarchy, init, init_tilde, root_average, joint_init) if share_tables else None
    agents: list[MaxQQ] = []
    common = dict(alpha=alpha, gamma=gamma, epsilon=epsilon, joint_levels=levels, episode_end=episode_end,
                  cache_keys=cache_keys, **({} if all_goals is None else {"all_goals": all_goals}))

    joint_key = same_subtask if joint_context == "same" else None

    board = Board(n_agents, joint_context, [subtask_vocab(hierarchy, d) for d in range(levels)])
    for j in range(n_agents):
        context = partial(board.context, j) if levels else None
        if mode == "neural":
            from deepmaxq.learners.neural_maxq import build_neural_maxq

            member_seed = int(np.random.SeedSequence((seed, j)).generate_state(1)[0])
            agent = build_neural_maxq(hierarchy, encoder=features, neural=neural, init=init, rng=rngs[j],
                                      seed=member_seed, context=context, joint_key=joint_key,
                                      backend=agents[0].backend if share_tables and agents else None, **common)
        else:
            agent = MaxQQ(hierarchy, rng=rngs[j], init=init, init_tilde=init_tilde, root_average=root_average,
                          leaf_alpha=leaf_alpha, planning=planning, joint_init=joint_init,
                          joint_residual=joint_residual and levels > 0,
                          context=context, values=shared, joint_key=joint_key, **common)
        agent.tell = partial(board.tell, j)  # the board's entries start as "", as the agent's started
        agent.canonical_context, agent.context_example = board.canonical, board.example
        agents.append(agent)
    if kind == "coop" and agents and any(agents[0].has_claim):  # a child with a Claim: the team respects them
        for agent in agents:
            agent.claimants = agents  # the whole team, this agent included
    return Team(agents, shared=share_tables)
