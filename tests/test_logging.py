"""What a run logs at each evaluation, beside the greedy evaluation itself (metrics.jsonl and
TensorBoard, under stable ``charts/`` tags): the training episodes finished since the last
evaluation (``episode_return``, ``episode_steps``), ``values_stored``, ``steps_per_s`` and
each task's exploration rate (``charts/epsilon/<task>``, MAXQ learners; a team: agent 0's).

The episode figures are checked against gymnasium's own ``RecordEpisodeStatistics`` wrapped
around the training env, the epsilons against the trained agent's counters."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from gymnasium.wrappers import RecordEpisodeStatistics

from deepmaxq.experiments import run
from deepmaxq.experiments.config import load_config

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
CHARTS = ["charts/episode_return", "charts/episode_steps", "charts/values_stored", "charts/steps_per_s"]


def _rows(run_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def taxi(tmp_path_factory):
    """A Taxi MAXQ-Q run (TensorBoard on), its training env wrapped to record every episode."""
    recorders = []
    real = run.make_driver

    def make_driver(env, agent, domain=None):
        env = RecordEpisodeStatistics(env, buffer_length=10**6)
        recorders.append(env)
        return real(env, agent, domain)

    mp = pytest.MonkeyPatch()
    mp.setattr(run, "make_driver", make_driver)
    out = tmp_path_factory.mktemp("log") / "taxi"
    try:
        run.train(load_config(CONFIGS / "taxi_maxq.yaml", ["budget.steps=3000", "eval.every=1000"]), out, progress=False)
    finally:
        mp.undo()
    (rec,) = recorders
    return out, list(rec.return_queue), list(rec.length_queue)


def test_episode_figures_are_the_mean_over_the_episodes_since_the_last_evaluation(taxi):
    out, returns, lengths = taxi
    rows = _rows(out)
    assert [r["steps"] for r in rows] == [1000, 2000, 3000]
    assert len(returns) == rows[-1]["episodes"]
    prev = 0
    for r in rows:
        window = slice(prev, r["episodes"])
        assert r["charts/episode_return"] == pytest.approx(np.mean(returns[window]), abs=1e-12)
        assert r["charts/episode_steps"] == pytest.approx(np.mean(lengths[window]), abs=1e-12)
        assert r["charts/steps_per_s"] > 0 and math.isfinite(r["charts/steps_per_s"])
        prev = r["episodes"]
    assert rows[-1]["charts/values_stored"] == json.loads((out / "summary.json").read_text())["values_stored"]


def test_epsilon_per_task_is_the_learners_schedule_at_its_decision_count(taxi):
    out, _, _ = taxi
    agent = run.load(out)  # the final checkpoint: no step after the last evaluation
    last = _rows(out)[-1]
    composite = [(i, n.name) for i, n in enumerate(agent.nodes) if not n.primitive]
    assert {k for k in last if k.startswith("charts/epsilon/")} == {f"charts/epsilon/{name}" for _, name in composite}
    for i, name in composite:
        assert last[f"charts/epsilon/{name}"] == agent.epsilon(agent.decisions[i])
    assert 0.0 < last["charts/epsilon/Root"] < 1.0  # decayed from 1.0, not yet at its end


def test_tensorboard_has_the_charts_tags(taxi):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out, _, _ = taxi
    ea = EventAccumulator(str(out / "tb"))
    ea.Reload()
    tags = set(ea.Tags()["scalars"])
    assert set(CHARTS) | {"charts/epsilon/Root", "charts/epsilon/Navigate(R)", "eval/mean_return"} <= tags
    last = _rows(out)[-1]
    for tag in CHARTS:
        events = ea.Scalars(tag)
        assert [e.step for e in events] == [1000, 2000, 3000]
        assert events[-1].value == pytest.approx(last[tag], rel=1e-6)  # stored as float32


def test_a_team_logs_agent_0s_epsilons_and_a_flat_learner_none(tmp_path):
    cfg = load_config(CONFIGS / "trash_coop.yaml", ["budget.steps=800", "eval.every=800", "logger.tensorboard=false"])
    run.train(cfg, tmp_path / "team", progress=False)
    team = run.load(tmp_path / "team")
    row = _rows(tmp_path / "team")[-1]
    a0 = team.agents[0]
    eps = {k: v for k, v in row.items() if k.startswith("charts/epsilon/")}
    assert eps == {f"charts/epsilon/{n.name}": a0.epsilon(a0.decisions[i]) for i, n in enumerate(a0.nodes) if not n.primitive}
    assert set(CHARTS) - {"charts/episode_return", "charts/episode_steps"} <= set(row)

    flat = load_config(CONFIGS / "taxi_flat_q.yaml", ["budget.steps=500", "eval.every=500", "logger.tensorboard=false"])
    run.train(flat, tmp_path / "flat", progress=False)
    row = _rows(tmp_path / "flat")[-1]
    assert not [k for k in row if k.startswith("charts/epsilon/")]
    assert {"charts/values_stored", "charts/steps_per_s"} <= set(row)
