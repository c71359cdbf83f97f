"""Evaluations draw independent, reproducible noise per episode (fixed evaluation seeds, not
one seed reused): on rainy Taxi the exactly optimal policy scores its true value, ~3.96."""

import gymnasium as gym
import numpy as np

from deepmaxq import EVAL_SEED, Learner, load_config
from deepmaxq.domain import get_domain
from deepmaxq.exact.solver import model_arrays, value_iteration
from deepmaxq.envs.taxi.hierarchy import start_states


class Greedy(Learner):
    """A fixed policy behind the agent contract."""

    training = False

    def __init__(self, policy):
        self.policy = policy

    def reset(self):
        pass

    def act(self, obs, mask=None, polled=False):
        return int(self.policy[int(obs)])

    def observe(self, reward, obs, terminated, truncated=False, *, discount=None, events=frozenset()):
        pass

    def state_dict(self):
        return {}

    def load_state_dict(self, state):
        pass

    def episode_state(self):
        return None

    def set_episode_state(self, state):
        pass


def test_rainy_taxi_optimum_scores_its_true_value():
    P = gym.make("Taxi-v4", is_rainy=True).unwrapped.P
    V = value_iteration(P, 500, 6)
    R, M = model_arrays(P, 500, range(6), 1.0)
    Vx = np.append(V, 0.0)
    policy = np.stack([R[a] + M[a] @ Vx for a in range(6)]).argmax(axis=0)
    exact = float(np.mean([V[s] for s in start_states()]))
    cfg = load_config(data={"env": {"id": "taxi", "kwargs": {"is_rainy": True}}, "learner": {"name": "maxq"},
                            "budget": {"steps": 1}})
    dom = get_domain("taxi")
    ev = dom.greedy_evaluation(Greedy(policy), dom.parse_kwargs(cfg.env.kwargs), cfg)
    assert ev["eval_episodes"] == 300
    # 300 independent episodes: the sample mean is within a few standard errors of the exact value
    assert abs(ev["mean_return"] - exact) < 1.0, (ev, exact)
    assert ev == dom.greedy_evaluation(Greedy(policy), dom.parse_kwargs(cfg.env.kwargs), cfg)  # reproducible
    assert EVAL_SEED == cfg.eval.seed


def test_an_untrained_greedy_agent_is_reported_stuck_not_silently_cut():
    """All values 0: the greedy taxi repeats one move (an illegal pickup or a wall) for ever; the evaluation
    says so (``stuck``), and the default evaluation of a user's domain does too."""
    from deepmaxq import MaxQQ, maxq_team
    from deepmaxq.envs.taxi.hierarchy import taxi_hierarchy

    cfg = load_config(data={"env": {"id": "taxi"}, "learner": {"name": "maxq"}, "budget": {"steps": 1}})
    dom = get_domain("taxi")
    agent = MaxQQ(taxi_hierarchy())
    agent.training = False
    ev = dom.greedy_evaluation(agent, dom.parse_kwargs({}), cfg)
    assert ev["mean_return"] <= -200.0 and ev["stuck"] == 1.0

    from firefighters import firefighters_hierarchy

    cfg = load_config(data={"env": {"id": "firefighters"}, "learner": {"name": "coop"}, "budget": {"steps": 1},
                            "eval": {"episodes": 20}})
    dom = get_domain("firefighters")
    team = maxq_team(firefighters_hierarchy(), 2)
    team.training = False
    ev = dom.greedy_evaluation(team, dom.parse_kwargs({}), cfg)
    assert ev["finished"] + ev["stuck"] == 1.0 and ev["stuck"] > 0.5


def _agv_cfg(episodes, learner):
    data = {"env": {"id": "agv", "kwargs": {"regime": "slow"}}, "learner": learner, "budget": {"sim_time": 600},
            "eval": {"horizon": 600}}
    if episodes is not None:
        data["eval"]["episodes"] = episodes
    return load_config(data=data)


def test_agv_evaluation_averages_independent_arrival_streams_and_says_how_many():
    from deepmaxq.envs.agv.domain import STREAM_STRIDE, eval_streams
    from deepmaxq.envs.agv.rules import evaluate_rule

    dom = get_domain("agv")
    one = _agv_cfg(None, {"name": "rule", "rule": "nsf"})
    three = _agv_cfg(3, {"name": "rule", "rule": "nsf"})
    # stream 0 is the single stream of every earlier AGV figure; the others are apart from every seed's
    assert eval_streams(one) == [EVAL_SEED]
    assert eval_streams(three) == [EVAL_SEED + k * STREAM_STRIDE for k in range(3)]
    kw = dom.parse_kwargs(one.env.kwargs)
    single = dom.rules["nsf"](kw, one)
    assert single["eval_episodes"] == 1 and single["throughput"] == evaluate_rule(kw.config, "nsf", 600, EVAL_SEED)["throughput"]
    ev = dom.rules["nsf"](kw, three)
    each = [evaluate_rule(kw.config, "nsf", 600, s)["throughput"] for s in eval_streams(three)]
    assert len(set(each)) > 1, "the streams must differ"
    assert ev["eval_episodes"] == 3 and np.isclose(ev["throughput"], np.mean(each))
    assert np.isclose(sum(ev["delivered_by_type"]), ev["delivered"]) and ev["seeds"] == eval_streams(three)
    assert np.isclose(ev["throughput_min"], min(each)) and np.isclose(ev["throughput_std"], np.std(each))
    assert np.isclose(ev["fraction_of_bound"], ev["throughput"] / ev["capacity_bound"])


def test_agv_greedy_evaluation_runs_each_stream_and_is_reproducible():
    """A (greedy, untrained) team: one run per stream, the watch's counts summed, the same figures again."""
    from deepmaxq.experiments.run import build_agent

    dom = get_domain("agv")
    cfg = _agv_cfg(2, {"name": "coop", "joint_init": "init"})
    kw = dom.parse_kwargs(cfg.env.kwargs)
    agent = build_agent(cfg, np.random.default_rng(0))
    agent.training = False
    ev = dom.greedy_evaluation(agent, kw, cfg)
    assert ev["eval_episodes"] == 2 and {"throughput_std", "throughput_min", "circling", "stuck_agvs"} <= set(ev)
    fresh = build_agent(cfg, np.random.default_rng(0))
    fresh.training = False
    assert ev == dom.greedy_evaluation(fresh, kw, cfg)  # reproducible
    single = dom.greedy_evaluation(fresh, kw, _agv_cfg(None, {"name": "coop", "joint_init": "init"}))
    assert single["eval_episodes"] == 1 and "throughput_std" not in single


def test_one_agv_stream_reports_its_run_as_it_is():
    """With one stream the figures are the run's own (``delivered`` an integer, as before streams)."""
    from deepmaxq.experiments.run import build_agent

    dom = get_domain("agv")
    cfg = _agv_cfg(None, {"name": "coop", "joint_init": "init"})
    agent = build_agent(cfg, np.random.default_rng(0))
    agent.training = False
    ev = dom.greedy_evaluation(agent, dom.parse_kwargs(cfg.env.kwargs), cfg)
    assert isinstance(ev["delivered"], int) and ev["eval_episodes"] == 1
    # the shop's counts as a rule reports them, and the stream as a list, not a number a table averages
    assert sum(ev["delivered_by_type"]) == ev["delivered"] and ev["arrived"] >= ev["lost"] >= 0
    assert ev["seeds"] == [EVAL_SEED] and "seed" not in ev
    rule = dom.rules["nsf"](dom.parse_kwargs(cfg.env.kwargs), cfg)
    assert rule["seeds"] == [EVAL_SEED] and "seed" not in rule and {"arrived", "lost", "delivered_by_type"} <= set(rule)


def test_eval_polled_reaches_every_domain_and_the_loaded_agent(tmp_path):
    """``eval.polled`` is honoured by ``Domain.greedy_evaluation`` for any domain (it was read by
    Taxi's evaluation alone, and a flat learner's evaluation raised TypeError on it)."""
    from deepmaxq.experiments.run import load, train

    seen = []

    class Spy(Greedy):
        def act(self, obs, mask=None):
            seen.append(self.polled)
            return super().act(obs)

    dom = get_domain("taxi")
    for polled in (True, False):
        cfg = load_config(data={"env": {"id": "taxi"}, "learner": {"name": "maxq"}, "budget": {"steps": 1},
                                "eval": {"polled": polled}})
        spy, seen[:] = Spy(np.zeros(500, dtype=int)), []
        spy.polled = False
        dom.greedy_evaluation(spy, dom.parse_kwargs({}), cfg)
        assert set(seen) == {polled} and spy.polled is False  # polled throughout, restored after
    for learner in ("flat_q", "maxq"):
        cfg = load_config(data={"env": {"id": "taxi"}, "learner": {"name": learner}, "budget": {"steps": 400},
                                "eval": {"every": 200, "polled": True}, "logger": {"tensorboard": False}})
        train(cfg, tmp_path / learner, progress=False)
        agent = load(tmp_path / learner)
        assert agent.polled is True and agent.training is False
    from deepmaxq.experiments.run import build_agent

    team = build_agent(_agv_cfg(None, {"name": "coop", "joint_init": "init"}), np.random.default_rng(0))
    team.polled = True  # a team sets it on every agent
    assert team.polled and all(a.polled for a in team.agents)
