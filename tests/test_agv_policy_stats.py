"""scripts/agv_policy_stats.py on a short slow-travel coop run: its counts add up."""

from __future__ import annotations

from pathlib import Path

import pytest
from script_util import load_script

from deepmaxq.envs.agv.config import AGVConfig
from deepmaxq.envs.agv.domain import make_env, parse_kwargs
from deepmaxq.envs.agv.rules import RuleDriver
from deepmaxq.envs.agv.sim import AGVSim
from deepmaxq.experiments.config import load_config
from deepmaxq.experiments.drivers import AECDriver
from deepmaxq.experiments.run import load, train

ROOT = Path(__file__).resolve().parent.parent


def test_every_delivery_is_one_da_success_and_every_start_is_counted(tmp_path, capsys):
    cfg = load_config(ROOT / "configs" / "agv_slow_coop_shared.yaml",
                      ["budget.sim_time=8000", "eval.every=8000", "eval.horizon=500", "logger.tensorboard=false"])
    train(cfg, out=tmp_path / "run", progress=False)
    mod = load_script("agv_policy_stats")
    st = mod.policy_stats(tmp_path / "run", horizon=2000.0)
    assert st["delivered"] > 0 and st["sim_time"] >= 2000.0
    # only an AGV's own Unload at UD delivers, and that is DAi's success event
    assert sum(n for k, n in st["succeeded"].items() if k.startswith("DA")) == st["delivered"]
    assert sum(st["choices"].values()) == sum(st["started"].values())
    assert 0 < st["moves"]["shortest"] <= st["moves"]["made"]  # no route beats a shortest path
    for name, n in st["started"].items():
        ended = st["succeeded"][name] + st["unfinished"][name]
        if name == "Wait":  # a primitive: chosen, never entered
            assert ended == 0
        else:  # at most one trip per AGV still running when the horizon ends
            assert n - cfg.env.kwargs["n_agvs"] <= ended <= n, name
    for fr in st["machines"]:  # every second of every machine is busy, blocked or starved
        assert abs(sum(fr.values()) - 1.0) < 1e-9 and min(fr.values()) >= 0.0
    # Root's joint C(DAi) at UD, empty: a DAi starts only with an assembly waiting and ends when
    # none is left, so no entry there has output 0; the context counts the other AGVs only
    contested = st["contested"]
    assert contested and all(1 <= c <= 3 and 0 <= n < cfg.env.kwargs["n_agvs"] for c, n in contested)
    mod.main([str(tmp_path / "run"), "--horizon", "1000", "--top", "3", "--rule", "nsf"])
    out = capsys.readouterr().out
    assert out.startswith("throughput ") and "DA trips ended unfinished:" in out and "% detour" in out
    assert "| machine | busy | blocked (output full) | starved (input empty) | NSF busy / blocked / starved |" in out
    assert "| output i \\ others on DAi | 0 |" in out
    assert "| Root's C(DMi) / C(DAi) at UD |" in out
    values = st["machine_values"]  # the slow factory's four machines, each a DM and a DA cell
    assert len(values) == 4 and all(set(v) == {"DM", "DA"} for v in values)
    rows = st["root_choices"]  # every greedy Root decision of an empty AGV at UD, counted once
    assert st["root_decisions"] > 0 and sum(r["chosen"] for r in rows) == st["root_decisions"]
    assert all(r["chosen"] <= r["available"] <= st["root_decisions"] for r in rows)
    assert "| child | could start | chosen | V | C | V + C |" in out
    assert "executions that came back to a situation they had been in:" in out


def test_root_choices_read_what_the_greedy_choice_compares(tmp_path):
    """Without ``root_average`` (and no pseudo-reward at Root) the choice is the argmax of V + C
    over the children the recorder lists, at every decision it logs."""
    cfg = load_config(ROOT / "configs" / "agv_slow_coop_shared.yaml",
                      ["budget.sim_time=4000", "eval.every=4000", "eval.horizon=200", "logger.tensorboard=false",
                       "~learner.root_average"])
    train(cfg, out=tmp_path / "run", progress=False)
    mod = load_script("agv_policy_stats")
    team = load(tmp_path / "run")
    choices = mod.RootChoices(team)
    driver = AECDriver(make_env(parse_kwargs(cfg.env.kwargs), 1500.0, 7), team, clock="sim_time")
    driver.reset()
    while not driver.step(auto_reset=False)[1]:
        pass
    assert len(choices.log) > 10
    for chosen, children in choices.log:
        assert chosen in children
        assert sum(children[chosen]) == pytest.approx(max(v + c for v, c in children.values()), abs=1e-9)


def test_machine_tally_blocked_means_a_full_output_and_times_add_up():
    """The tally's three states, read off the shop at every move of a rule run: blocked only
    with the output buffer full, busy exactly while a job runs, and the seconds add up to the
    horizon."""
    mod = load_script("agv_policy_stats")
    config = AGVConfig(regime="slow")
    sim = AGVSim(config, 3, horizon=3000.0)
    ds = sim.reset()
    rule = RuleDriver(sim, "nsf", macro=False)
    tally = mod.MachineTally(sim)
    cap, seen = config.buffer_capacity, set()
    while not sim.done:
        d = ds[0]
        ds = sim.step({d.agent: rule.act(d)})
        tally.sample()
        for i, k in enumerate(tally._state):
            seen.add(k)
            full = sim.out_items[i] + sim.out_res[i] >= cap
            assert (k == 0) == sim.busy[i] and (k != 1 or full) and (k != 2 or sim.in_items[i] == 0)
    assert seen == {0, 1, 2}  # NSF's slow shop has all three
    for row in tally.seconds:
        assert abs(sum(row) - sim.time) < 1e-6
    tp, fractions = mod.rule_machines(config, "nsf", 3000.0, 3)
    assert tp == sim.delivered / sim.time and fractions == tally.fractions()


def test_contested_completions_read_each_joint_context_form():
    """The same three Root entries of DA2 keyed as ``same`` (a count), as a multiset (the
    others' subtask names) and as ``counts`` (one count per subtask of the vocabulary) give the
    same table; entries of another cell or a loaded AGV are left out."""
    from types import SimpleNamespace

    from deepmaxq.envs.agv.hierarchy import agv_hierarchy
    from deepmaxq.envs.agv.sim import EMPTY
    from deepmaxq.values.features import subtask_vocab

    mod = load_script("agv_policy_stats")
    config = AGVConfig(regime="slow")
    h = agv_hierarchy(config)
    root = h.nodes[h.root]
    da2 = next(sl for sl in root.slots if h.nodes[sl.target].name == "DA2")
    ud = config.floor.loc("UD")
    vocab = subtask_vocab(h, 0)

    def counts(*names):
        return tuple(names.count(v) for v in vocab)

    forms = {
        "same": {1: 2, 0: 0},
        "multiset": {1: ("DA2", "DA2", "DM1"), 0: ("DM1", "DM3", "Wait")},
        "counts": {1: counts("DA2", "DA2", "DM1"), 0: counts("DM1", "DM3", "Wait")},
    }
    for form, ctx in forms.items():
        table = {((ud, EMPTY, 1), ctx[1]): 5.0, ((ud, EMPTY, 2), ctx[0]): 7.0,
                 ((ud + 1, EMPTY, 1), ctx[0]): 9.0, ((ud, 3, 1), ctx[0]): 11.0}  # another cell; loaded
        C = {root.id: {sl.index: (table if sl is da2 else {}) for sl in root.slots}}
        agent = SimpleNamespace(joint_levels=1, h=h, values=SimpleNamespace(C=C))
        team = SimpleNamespace(agents=[agent], config=SimpleNamespace(env=SimpleNamespace(kwargs={"regime": "slow"})))
        assert mod.contested_completions(team) == {(1, 2): [5.0], (2, 0): [7.0]}, form


def test_machine_values_read_the_one_untaken_cell_of_each_machine():
    """C(DMi) at UD (input empty, a part waiting, nobody else on it) and C(DAi) (one assembly,
    nobody else): the mean over those entries only, None for a machine without one."""
    from types import SimpleNamespace

    from deepmaxq.envs.agv.hierarchy import agv_hierarchy
    from deepmaxq.envs.agv.sim import EMPTY

    mod = load_script("agv_policy_stats")
    config = AGVConfig(regime="slow")
    h = agv_hierarchy(config)
    root = h.nodes[h.root]
    ud = config.floor.loc("UD")
    tables = {  # same context: how many others run the subtask
        "DM1": {((ud, EMPTY, 0, 1), 0): 4.0, ((ud, EMPTY, 0, 1), 1): 99.0, ((ud, EMPTY, 1, 1), 0): 99.0,
                ((ud + 1, EMPTY, 0, 1), 0): 99.0},
        "DA1": {((ud, EMPTY, 1), 0): 6.0, ((ud, EMPTY, 2), 0): 99.0, ((ud, 3, 1), 0): 99.0},
        "DA3": {((ud, EMPTY, 1), 0): 2.0},
    }
    C = {root.id: {sl.index: tables.get(h.nodes[sl.target].name, {}) for sl in root.slots}}
    agent = SimpleNamespace(joint_levels=1, h=h, values=SimpleNamespace(C=C))
    team = SimpleNamespace(agents=[agent], config=SimpleNamespace(env=SimpleNamespace(kwargs={"regime": "slow"})))
    assert mod.machine_values(team) == [{"DM": 4.0, "DA": 6.0}, {"DM": None, "DA": None},
                                        {"DM": None, "DA": 2.0}, {"DM": None, "DA": None}]
    selfish = SimpleNamespace(agents=[SimpleNamespace(joint_levels=0)], config=team.config)
    assert mod.machine_values(selfish) == [] and mod.contested_completions(selfish) == {}


def test_bad_arguments_are_one_line(tmp_path, capsys):
    """A directory that is no run, a rule's run, a non-positive horizon: one line, exit 2 (tracebacks before)."""
    mod = load_script("agv_policy_stats")
    rule = tmp_path / "nsf"
    train(load_config(Path(__file__).parent.parent / "configs" / "agv_slow_nsf.yaml",
                      ["budget.sim_time=50", "eval.horizon=50", "logger.tensorboard=false"]), rule)
    for argv, message in (([str(tmp_path / "none")], "is not a directory"), ([str(rule)], "fixed rule"),
                          ([str(rule), "--horizon", "-5"], "--horizon must be > 0")):
        with pytest.raises(SystemExit) as e:
            mod.main(argv)
        assert e.value.code == 2 and message in capsys.readouterr().err.splitlines()[-1]
