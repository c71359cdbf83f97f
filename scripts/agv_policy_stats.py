"""Where a learned AGV team's time goes: its top-level choices, and the trips that came to nothing.

    python scripts/agv_policy_stats.py RUN_DIR [--horizon 5000] [--top 12] [--rule nsf]

Runs the run's greedy team on its own evaluation stream (the arrivals `deepmaxq eval` scores
it on, from an empty shop), in hierarchical execution whatever its ``eval.polled`` (a polled
team re-chooses at every step, so no trip would run to its end), and prints the throughput;
the most frequent top-level choices by where the AGV stood and what it carried; and, per top-level subtask, how often it started,
ended on its success event (the AGV's own Unload), and ended without it -- the part or
assembly it went for was taken by another AGV or the drop-off buffer filled first, so the
trip was wasted; and the primitive moves of the navigations that reached their target
against the shortest paths' (detours); and each machine's time busy, blocked (idle with a part
waiting, because its output buffer is full) and starved (idle, its input buffer empty): which
machines a fleet serves is what separates the slow factory's strong and weak seeds
(docs/results.md). ``--rule nsf`` (or fcfs, hqf) prints the machines' times of that rule on the
same arrival stream beside them. Every delivered assembly is one DAi success, which the tests
check. For a tabular cooperative team it also prints Root's completion C(Root, s, DAi) for an
empty AGV at UD, averaged over i and the cells' keys, by machine i's output contents and by how
many other AGVs run DAi (the joint context): whether the values say that a trip others are
already on is worth less (docs/results.md, "AGV at scale"); and, beside each machine's times,
Root's C(DMi) and C(DAi) there with no other AGV on them: whether the values of the machines a
fleet leaves starved are low; and, at the run's own greedy Root decisions of an empty AGV at UD,
each child's V(child, s) and C(Root, s, child) as the choice read them: what the choice compared
(with ``root_average`` the greedy choice reads the average instead of C). Last, the subtask
executions that came back to a situation they had been in (the evaluation's ``circling``): which
AGV, since when, where, in which execution.
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

from deepmaxq.domain import EVAL_SEED, CircleWatch
from deepmaxq.envs.agv.domain import make_env, parse_kwargs
from deepmaxq.envs.agv.rules import RULES, RuleDriver
from deepmaxq.envs.agv.sim import EMPTY, OBS_LOAD, OBS_LOC, AGVSim, load_name
from deepmaxq.errors import DeepMaxQError, RunDirError
from deepmaxq.experiments.drivers import AECDriver
from deepmaxq.experiments.run import load
from deepmaxq.values.features import subtask_vocab


def _instrument(agent, layout, choices: Counter, started: Counter, succeeded: Counter, unfinished: Counter,
                moves: Counter) -> None:
    """Count agent's top-level (depth 1) choices as it acts and their ends as it observes, and
    each navigation's (depth 2) moves until it reaches its target (on the run's ``layout``)."""
    act, observe, by_name = agent.act, agent.observe, agent.h.by_name
    m = layout.n_stations
    agent.trace = []
    nav: list = []  # [start cell, target cell, moves] of the navigation under way

    def counting_act(obs, *args, **kw):
        n = len(agent.trace)
        action = act(obs, *args, **kw)
        for kind, depth, name in agent.trace[n:]:
            if depth == 1 and kind in ("enter", "act"):
                choices[(layout.name(obs[OBS_LOC]), load_name(obs[OBS_LOAD], m), name)] += 1
                started[name] += 1
            elif depth == 2 and kind == "enter" and name.startswith("Nav("):
                nav[:] = [obs[OBS_LOC], layout.loc(name[4:-1]), 0]
            elif depth == 3 and nav:
                nav[2] += 1
        return action

    def counting_observe(reward, obs, terminated, truncated=False, **kw):
        n = len(agent.trace)
        observe(reward, obs, terminated, truncated, **kw)
        events = kw.get("events", frozenset())
        for kind, depth, name in agent.trace[n:]:
            if depth == 1 and kind == "exit":
                (succeeded if by_name[name].succeeded(events) else unfinished)[name] += 1
            elif depth == 2 and kind == "exit" and nav:
                start, target, made = nav
                if obs[OBS_LOC] == target:  # arrived (not ended because its parent did)
                    moves["made"] += made
                    moves["shortest"] += len(layout.path(start, target))
                nav.clear()

    agent.act, agent.observe = counting_act, counting_observe


MACHINE_STATES = ("busy", "blocked", "starved")


class MachineTally:
    """Seconds each machine spends busy, blocked (idle with a part in its input buffer: the
    machine starts whenever its output has room, so its output is full) and starved (idle,
    input empty), from the shop's state read at every decision and counted until the next
    one (decisions come at every move, so a change is placed to within one move)."""

    def __init__(self, sim: AGVSim):
        self.sim = sim
        self.seconds = [[0.0] * len(MACHINE_STATES) for _ in sim.busy]
        self._at, self._state = sim.time, self._read()

    def _read(self) -> list[int]:
        return [0 if busy else 1 if waiting else 2 for busy, waiting in zip(self.sim.busy, self.sim.in_items)]

    def sample(self) -> None:
        """After a step: the last state read lasted until now."""
        now = self.sim.time
        for row, k in zip(self.seconds, self._state):
            row[k] += now - self._at
        self._at, self._state = now, self._read()

    def fractions(self) -> list[dict[str, float]]:
        """Per machine, the share of the time so far in each state (they sum to 1)."""
        total = self._at or 1.0
        return [{name: x / total for name, x in zip(MACHINE_STATES, row)} for row in self.seconds]


def rule_machines(config, rule: str, horizon: float, seed: int) -> tuple[float, list[dict[str, float]]]:
    """A dispatching rule's throughput and :class:`MachineTally` fractions on stream ``seed``,
    driven move by move (``macro=False``) so that its decisions come as often as a learner's."""
    sim = AGVSim(config, seed, horizon=horizon)
    ds = sim.reset()
    rule_driver = RuleDriver(sim, rule, macro=False)
    tally = MachineTally(sim)
    while not sim.done:
        d = ds[0]
        ds = sim.step({d.agent: rule_driver.act(d)})
        tally.sample()
    return sim.delivered / sim.time, tally.fractions()


def _root_entries(team, prefix: str | tuple[str, ...], at: str):
    """Root's joint C(Root, s, child) entries of a tabular coop team for the children named
    ``prefix``i, for an empty AGV at ``at``: (child name, key without the AGV's cell and load,
    how many others run the child, value), agent 0's tables where each AGV has its own. Nothing
    where the team has no joint tables (selfish, neural)."""
    agent = team.agents[0]
    if not getattr(agent, "joint_levels", 0) or not hasattr(agent.values, "C"):
        return
    h, root = agent.h, agent.h.root
    vocab = subtask_vocab(h, 0)
    where = parse_kwargs(team.config.env.kwargs).config.floor.loc(at)
    for slot in h.nodes[root].slots:
        name = h.nodes[slot.target].name
        if not name.startswith(prefix):
            continue
        for (base, others), c in agent.values.C[root][slot.index].items():
            if base[0] != where or base[1] != EMPTY:
                continue
            if isinstance(others, int):  # joint_context "same"
                n = others
            elif others and isinstance(others[0], str):  # "multiset" / "ordered": the others' subtasks
                n = others.count(name)
            else:  # "counts": one count per subtask of the vocabulary
                n = others[vocab.index(name)]
            yield name, base[2:], n, c


def contested_completions(team, at: str = "UD") -> dict[tuple[int, int], list[float]]:
    """Root's C(Root, s, DAi) entries for an empty AGV at ``at``: the values by (output contents
    i, how many others run DAi), over every i. Empty when the team has no joint tables."""
    out: dict[tuple[int, int], list[float]] = {}
    for _, (contents,), n, c in _root_entries(team, "DA", at):
        out.setdefault((contents, n), []).append(c)
    return out


def machine_values(team, at: str = "UD") -> list[dict[str, float | None]]:
    """Per machine i, Root's C for an empty AGV at ``at`` with no other AGV on the subtask: DMi
    with input i empty and a part i in the warehouse, DAi with one assembly waiting (the mean
    over the entries, None where there is none): which machines the values say are worth a
    trip. Empty when the team has no joint tables."""
    cells: dict[str, list[float]] = {}
    for name, rest, n, c in _root_entries(team, ("DM", "DA"), at):
        if n == 0 and rest == ((0, 1) if name.startswith("DM") else (1,)):
            cells.setdefault(name, []).append(c)
    if not cells:
        return []
    h = team.agents[0].h
    m = sum(h.nodes[sl.target].name.startswith("DM") for sl in h.nodes[h.root].slots)
    return [{k: (sum(v) / len(v) if (v := cells.get(f"{k}{i}")) else None) for k in ("DM", "DA")} for i in range(1, m + 1)]


class RootChoices:
    """At each greedy Root decision of an empty AGV at ``at``, each child that may start there
    (claims aside) with V(child, s) and C(Root, s, child), and the child chosen: installed on
    each value backend of a tabular team (one where the tables are shared), nothing otherwise."""

    def __init__(self, team, at: str = "UD"):
        self.log: list[tuple[int, dict[int, tuple[float, float]]]] = []  # (chosen, {child: (V, C)}) per decision
        agent = team.agents[0]
        self.names = [n.name for n in agent.h.nodes]
        if not hasattr(agent.values, "C"):
            return
        where = parse_kwargs(team.config.env.kwargs).config.floor.loc(at)
        for backend in {id(a.backend): a.backend for a in team.agents}.values():
            self._install(backend, agent.h, where)

    def _install(self, b, h, where) -> None:
        greedy = b.greedy

        def recording(nid, s, depth, ctx, average=False, skip=()):
            best = greedy(nid, s, depth, ctx, average, skip)
            if nid == h.root and best is not None and s[OBS_LOC] == where and s[OBS_LOAD] == EMPTY:
                self.log.append((best[1], {
                    child: (b.evaluate(child, s, depth + 1, ctx, average),
                            b.values.completion(nid, slot, b.keys.qkey(key, depth, ctx, child)))
                    for slot, child, key in b.keys.children(nid, s) if child not in skip}))
            return best

        b.greedy = recording

    def table(self) -> list[dict]:
        """Per child that could start: how often, how often chosen, mean V and mean C, in the
        hierarchy's order."""
        seen: dict[int, list[tuple[float, float]]] = {}
        for _, children in self.log:
            for child, vc in children.items():
                seen.setdefault(child, []).append(vc)
        chosen = Counter(child for child, _ in self.log)
        rows = []
        for child, vcs in sorted(seen.items()):
            v, c = (sum(x) / len(vcs) for x in zip(*vcs))
            rows.append({"child": self.names[child], "available": len(vcs), "chosen": chosen[child], "V": v, "C": c})
        return rows


class StuckWatch(CircleWatch):
    """:class:`~deepmaxq.domain.CircleWatch` that also notes, for each execution it counts, the
    time, the AGV, its cell and load and the execution's tasks."""

    def __init__(self, env, team):
        super().__init__()
        self.env, self.team, self.found = env, team, []

    def _see(self, name, obs, stack) -> None:
        before = self.circling
        super()._see(name, obs, stack)
        if self.circling > before:
            nodes = self.team.agents[self.env.possible_agents.index(name)].nodes
            lay = self.env.sim.layout
            self.found.append({"time": self.env.sim.time, "agv": name, "at": lay.name(obs[OBS_LOC]),
                               "carrying": load_name(obs[OBS_LOAD], lay.n_stations),
                               "execution": " > ".join(nodes[n].name for n, _ in stack) + " > " + nodes[stack[-1][1]].name})


def policy_stats(run_dir: str | Path, horizon: float = 5000.0, rule: str | None = None) -> dict:
    """The counts this script prints, for the greedy team of an AGV run directory."""
    team = load(run_dir)
    cfg = team.config
    if cfg.env.id != "agv" or not hasattr(team.agents[0], "h"):
        raise RunDirError(f"{run_dir}: not a hierarchical AGV run")
    team.polled = False  # trips are counted as the hierarchy runs them: polled, none runs to its end
    env = make_env(parse_kwargs(cfg.env.kwargs), horizon, EVAL_SEED + cfg.seed)
    counts: dict[str, Counter] = {k: Counter() for k in ("choices", "started", "succeeded", "unfinished", "moves")}
    for agent in team.agents:
        _instrument(agent, env.sim.layout, **counts)
    driver = AECDriver(env, team, clock="sim_time")
    driver.reset()
    tally, choices, watch = MachineTally(env.sim), RootChoices(team), StuckWatch(env, team)
    while not watch.step(driver)[1]:
        tally.sample()
    sim = env.sim
    out = {"throughput": sim.delivered / sim.time, "delivered": sim.delivered, "sim_time": sim.time,
           "machines": tally.fractions(), "contested": contested_completions(team),
           "machine_values": machine_values(team), "root_choices": choices.table(),
           "root_decisions": len(choices.log), "circling": watch.found, "polled_eval": cfg.eval.polled, **counts}
    if rule is not None:
        out["rule_throughput"], out["rule_machines"] = rule_machines(sim.config, rule, horizon, EVAL_SEED + cfg.seed)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir")
    ap.add_argument("--horizon", type=float, default=5000.0, help="simulated seconds from an empty shop")
    ap.add_argument("--top", type=int, default=12, help="how many (location, load, choice) rows to print")
    ap.add_argument("--rule", choices=RULES, help="also a rule's machine times, same stream")
    args = ap.parse_args(argv)
    if not args.horizon > 0 or args.top < 0:
        ap.error("--horizon must be > 0 and --top >= 0")
    try:
        st = policy_stats(args.run_dir, args.horizon, args.rule)
    except DeepMaxQError as e:  # not a run, a rule's run, a checkpoint that will not load: one line
        ap.error(str(e))
    print(f"throughput {st['throughput']:.4f} ({st['delivered']} assemblies in {st['sim_time']:g} s)")
    if st["polled_eval"]:
        print("(hierarchical execution: each subtask runs to its end; the run's evaluations run polled, "
              "which deepmaxq eval scores)")
    print("\n| at | carrying | chose | times |\n|---|---|---|---|")
    for (at, carrying, name), n in st["choices"].most_common(args.top):
        print(f"| {at} | {carrying} | {name} | {n} |")
    print("\n| subtask | started | succeeded | ended unfinished |\n|---|---|---|---|")
    for name in sorted(st["started"]):
        print(f"| {name} | {st['started'][name]} | {st['succeeded'][name]} | {st['unfinished'][name]} |")
    for kind in ("DM", "DA"):
        begun = sum(n for k, n in st["started"].items() if k.startswith(kind))
        lost = sum(n for k, n in st["unfinished"].items() if k.startswith(kind))
        print(f"{kind} trips ended unfinished: {lost} of {begun} ({lost / max(begun, 1):.0%})")
    made, shortest = st["moves"]["made"], st["moves"]["shortest"]
    print(f"navigations that arrived: {made} moves, shortest paths {shortest} "
          f"({(made - shortest) / max(shortest, 1):.1%} detour)")
    head = ["machine", "busy", "blocked (output full)", "starved (input empty)"]
    if args.rule:
        head.append(f"{args.rule.upper()} busy / blocked / starved")
    values = st["machine_values"]
    if values:
        head.append("Root's C(DMi) / C(DAi) at UD")
    print(f"\n| {' | '.join(head)} |\n|{'---|' * len(head)}")
    for i, fr in enumerate(st["machines"], 1):
        row = f"| {i} | " + " | ".join(f"{fr[k]:.1%}" for k in MACHINE_STATES)
        if args.rule:
            row += " | " + " / ".join(f"{st['rule_machines'][i - 1][k]:.1%}" for k in MACHINE_STATES)
        if values:
            row += " | " + " / ".join("—" if v is None else f"{v:.2f}" for v in values[i - 1].values())
        print(row + " |")
    if values:
        print("(C(DMi): an empty AGV at UD, input i empty, a part i in the warehouse; C(DAi): one assembly "
              "waiting at Pi; no other AGV on the subtask; the mean over the entries)")
    if args.rule:
        print(f"{args.rule.upper()} on the same stream: throughput {st['rule_throughput']:.4f}")
    if st["contested"]:
        most = max(n for _, n in st["contested"])
        print("\nRoot's C(DAi) for an empty AGV at UD, mean (entries), by output contents i and others on DAi:")
        print(f"\n| output i \\ others on DAi | {' | '.join(str(n) for n in range(most + 1))} |\n|{'---|' * (most + 2)}")
        for contents in sorted({c for c, _ in st["contested"]}):
            cells = [st["contested"].get((contents, n)) for n in range(most + 1)]
            print(f"| {contents} | " + " | ".join(f"{sum(v) / len(v):.2f} ({len(v)})" if v else "—" for v in cells) + " |")
    if st["root_choices"]:
        print(f"\nRoot's greedy decisions of an empty AGV at UD ({st['root_decisions']}): each child that could "
              "start, V(child, s) and C(Root, s, child) as the choice read them, means over those decisions:")
        print("\n| child | could start | chosen | V | C | V + C |\n|---|---|---|---|---|---|")
        for r in st["root_choices"]:
            print(f"| {r['child']} | {r['available']} | {r['chosen']} | {r['V']:.2f} | {r['C']:.2f} | {r['V'] + r['C']:.2f} |")
    print(f"\nexecutions that came back to a situation they had been in: {len(st['circling'])}")
    for c in st["circling"]:
        print(f"  {c['agv']} from {c['time']:.0f} s at {c['at']} carrying {c['carrying']}: {c['execution']}")


if __name__ == "__main__":
    main()
