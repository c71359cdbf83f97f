"""Bad input through the Python API is refused where it is given, with a message that names it,
as the CLI refuses it; and a rule's run directory answers ``eval`` / ``load`` / ``trace`` as
documented. (The CLI's own bad-input table: tests/test_cli.py.)"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

import deepmaxq
from deepmaxq.cli import main
from deepmaxq.envs.agv.config import AGVConfig
from deepmaxq.envs.agv.hierarchy import agv_hierarchy
from deepmaxq.envs.agv.sim import AGVSim
from deepmaxq.envs.trash import TrashParallelEnv, trash_hierarchy
from deepmaxq.errors import ConfigError, RunDirError
from deepmaxq.learners.maxq import EpsilonSchedule, MaxQQ
from deepmaxq.learners.multi import maxq_team

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


def cli(*args) -> int:
    return main([str(a) for a in args])


# --------------------------------------------------------------------------- teams and learners
@pytest.mark.parametrize("call, message", [
    (lambda h: maxq_team(h, 2, alpha=-1), "alpha must be in \\(0, 1\\]"),
    (lambda h: maxq_team(h, 2, gamma=1.5), "gamma must be in \\[0, 1\\]"),
    (lambda h: maxq_team(h, 2, epsilon=0.1), "epsilon must be an EpsilonSchedule"),
    (lambda h: maxq_team(h, 2, joint_levels=5), "5 is too many: level 2 holds only primitive actions"),
    (lambda h: maxq_team(h, 2, joint_levels=-1), "an int >= 0"),
    (lambda h: maxq_team(h, 1), "coop needs at least 2 agents"),
    (lambda h: maxq_team(h, "2"), "n_agents must be an int"),
    (lambda h: maxq_team("Root", 2), "hierarchy must be a deepmaxq Hierarchy"),
    (lambda h: MaxQQ(h, alpha=2), "alpha must be in \\(0, 1\\]"),
    (lambda h: MaxQQ(h, gamma=-1), "gamma must be in \\[0, 1\\]"),
    (lambda h: EpsilonSchedule(2, 0, -1), "start and end are probabilities"),
])
def test_bad_learner_arguments_are_refused_where_they_are_given(call, message):
    with pytest.raises(ValueError, match=message):
        call(trash_hierarchy())


def test_a_selfish_team_of_one_and_a_coop_team_of_two_are_fine():
    assert len(maxq_team(trash_hierarchy(), 1, kind="selfish").agents) == 1
    assert len(maxq_team(trash_hierarchy(), 2, epsilon=EpsilonSchedule(1.0, 0.05, 100)).agents) == 2


def test_a_team_takes_pettingzoo_dicts_in_act_and_observe_and_counts_what_it_is_given():
    """The natural loop: ``act`` on the env's observation dict, ``observe`` on what ``step``
    returns (dicts of rewards, observations and flags); too few observations are an error, not
    a silent pairing of the wrong agents."""
    team = maxq_team(trash_hierarchy(), 2, rng=np.random.default_rng(1))
    env = TrashParallelEnv(seed=0)
    obs, _ = env.reset(seed=0)
    team.reset()
    for _ in range(30):
        actions = team.act(obs)
        assert set(actions) == set(env.possible_agents)
        obs, rewards, term, trunc, _ = env.step(actions)
        team.observe(rewards, obs, term, trunc)
    assert sum(a.decisions[a.h.root] for a in team.agents) >= 2  # both learned from the dicts
    first = next(iter(obs.values()))
    with pytest.raises(ValueError, match="one observation per agent \\(2, in agent order\\), got 1"):
        team.act([first])
    with pytest.raises(ValueError, match="one observation per agent \\(2, in agent order\\), got 1"):
        team.act({"robot_0": first})
    with pytest.raises(ValueError, match="one value per agent \\(2, in agent order\\), got 3"):
        team.observe([0.0, 0.0, 0.0], obs, False)
    with pytest.raises(ValueError, match="one value per agent \\(2, in agent order\\), got 3"):
        team.observe(np.zeros(3), obs, False)  # an array of rewards is per agent, never broadcast whole


def test_values_read_the_observation_as_act_does_and_a_context_is_checked_against_the_team():
    """value() / completion() take the ndarray or list act() takes; a context that names no
    subtask of the hierarchy, or the wrong number of others, is refused (it used to read some
    marginal silently); None is "nothing yet" and a multiset's order does not matter."""
    team = maxq_team(trash_hierarchy(), 2, rng=np.random.default_rng(1))
    env = TrashParallelEnv(seed=0)
    obs, _ = env.reset(seed=0)
    team.reset()
    for _ in range(200):
        obs, rewards, term, trunc, _ = env.step(team.act(obs))
        team.observe(rewards, obs, term, trunc)
    me, s = team.agents[0], next(iter(obs.values()))
    ctx = tuple(me.context(d) for d in range(me.joint_levels))
    assert me.value("Root", np.asarray(s), context=ctx) == me.value("Root", list(s), context=ctx) == me.value("Root", tuple(s), context=ctx)
    child = me.h.nodes[me.h.nodes[me.h.root].slots[0].target].name
    assert me.completion("Root", np.asarray(s), child, context=ctx) == me.completion("Root", tuple(s), child, context=ctx)
    assert me.value("Root", tuple(s), context=((None,),)) == me.value("Root", tuple(s), context=(("",),))
    with pytest.raises(ValueError, match=rf"one tuple per joint level \(1\), e.g. \(\('{re.escape(child)}',\),\)$"):
        me.value("Root", tuple(s))  # the example names this hierarchy's own subtask
    for team in (maxq_team(trash_hierarchy(), 3), maxq_team(trash_hierarchy(), 3, joint_context="counts"),
                 maxq_team(agv_hierarchy(AGVConfig()), 3, joint_levels=2)):  # the example is a valid context, in the team's form
        member = team.agents[0]
        example = tuple(member.context_example(d) for d in range(member.joint_levels))
        state = tuple(s) if "Nav(T1)" in member.h.by_name else AGVSim(AGVConfig()).reset()[0].obs
        assert member.value("Root", state, context=example) == member.value("Root", state, context=example)
    for bad, message in [((("Nope",),), "names the subtask each of the 1 other agents runs"),
                         (((child, child),), "names the subtask each of the 1 other agents runs")]:
        with pytest.raises(ValueError, match=message):
            me.value("Root", tuple(s), context=bad)
        with pytest.raises(ValueError, match=message):
            me.completion("Root", tuple(s), child, context=bad)
    three = maxq_team(trash_hierarchy(), 3)
    a, b = three.agents[0], sorted(me.h.nodes[sl.target].name for sl in me.h.nodes[me.h.root].slots)[:2]
    assert a.canonical_context(0, (b[1], None)) == ("", b[1])  # the sorted multiset the team keys by
    assert maxq_team(trash_hierarchy(), 3, joint_context="ordered").agents[0].canonical_context(0, (b[1], b[0])) == (b[1], b[0])
    with pytest.raises(ValueError, match="one count per subtask"):
        maxq_team(trash_hierarchy(), 3, joint_context="counts").agents[0].value("Root", tuple(s), context=((b[0], b[1]),))


def test_an_array_of_rewards_pays_each_agent_its_own_and_a_0d_array_pays_all():
    from deepmaxq.learners.multi import _per_agent

    assert _per_agent(np.array([1.0, 2.0]), 2) == [1.0, 2.0]
    assert _per_agent(np.float64(3.0), 2) == [3.0, 3.0]
    assert [float(x) for x in _per_agent(np.array(3.0), 2)] == [3.0, 3.0]


def test_a_domain_whose_n_agents_disagrees_with_its_env_is_a_config_error(tmp_path):
    from dataclasses import replace

    from deepmaxq.domain import get_domain

    trash = get_domain("trash")
    deepmaxq.register_domain("trash_three", replace(trash, name="trash_three", n_agents=lambda kw: 3))
    cfg = deepmaxq.load_config(CONFIGS / "trash_coop.yaml", ["env.id=trash_three", "budget.steps=100"])
    with pytest.raises(ConfigError, match="the env has 2 agents \\(possible_agents\\), the team 3"):
        deepmaxq.train(cfg, tmp_path / "run", progress=False)


def test_an_installed_domain_name_is_not_silently_replaced():
    with pytest.raises(ConfigError, match="'taxi' is an installed domain's name \\(pass replace=True\\)"):
        deepmaxq.register_domain("taxi", lambda: None)
    assert deepmaxq.get_domain("taxi").name == "taxi"


# --------------------------------------------------------------------------- a rule's run directory
@pytest.fixture(scope="module")
def rule_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("rule") / "fcfs"
    assert cli("train", CONFIGS / "agv_fcfs.yaml", "eval.horizon=500", "--out", out, "--no-progress") == 0
    return out


def test_a_rule_is_scored_over_eval_horizon_where_one_is_given(rule_run):
    summary = json.loads((rule_run / "summary.json").read_text())
    assert summary["eval"]["sim_time"] == pytest.approx(500.0, abs=1.0)  # not budget.sim_time's 5000
    assert summary["values_stored"] == 0 and summary["primitive_steps"] == 0


def test_eval_of_a_rule_run_scores_the_rule_again_and_load_and_trace_say_why_not(rule_run, capsys):
    summary = json.loads((rule_run / "summary.json").read_text())
    again = deepmaxq.evaluate(rule_run)
    assert {k: v for k, v in again.items() if k != "wall_s"} == {k: v for k, v in summary["eval"].items() if k != "wall_s"}
    with pytest.raises(RunDirError, match="evaluates a fixed rule: it has no trained agent"):
        deepmaxq.load(rule_run)
    capsys.readouterr()
    assert cli("trace", rule_run) == 2
    err = capsys.readouterr().err
    assert "fixed rule" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_an_error_in_a_hierarchy_callable_names_its_task_and_state():
    """A user's terminal predicate that raises, or an abstraction that returns a list, keeps its
    own traceback and gains a note naming the task (and child) and the state it was called on."""
    from deepmaxq import Hierarchy, Primitive, Task

    def learner(terminal, abstraction):
        h = Hierarchy("Root", [Task("Root", ["Go"], terminal=lambda s: s == 3),
                               Task("Go", ["Left"], terminal=terminal, abstraction=abstraction), Primitive("Left", 0)])
        agent = MaxQQ(h, rng=np.random.default_rng(0))
        agent.reset()
        return agent

    with pytest.raises(TypeError, match="not subscriptable") as err:
        learner(lambda s: s[5] == 0, lambda s: s).act(1)
    assert err.value.__notes__ == ["deepmaxq: raised in task 'Go': terminal(s), s = 1"]
    with pytest.raises(TypeError, match="unhashable type: 'list'") as err:
        learner(lambda s: False, lambda s: [s]).act(1)
    assert err.value.__notes__ == ["deepmaxq: raised in task 'Go', child 'Left' (its param, abstraction or terminal), s = 1"]
