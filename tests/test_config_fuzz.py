"""Fuzzing the config layer: random ``key=value`` overrides on every shipped config either
give a valid :class:`RunConfig` (which dumps and loads back to itself) or raise
:class:`ConfigError` with a one-line message -- never any other exception."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from deepmaxq.errors import ConfigError
from deepmaxq.experiments.config import dump_config, load_config, load_yaml, validate

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
FILES = ["taxi_maxq.yaml", "taxi_flat_q.yaml", "trash_coop.yaml", "trash_flat.yaml", "agv_coop.yaml", "agv_fcfs.yaml"]

KNOWN = [
    "seed", "mode", "env.id", "env.kwargs", "env.kwargs.n_robots", "env.kwargs.max_steps", "env.kwargs.n_agvs",
    "env.kwargs.regime", "env.kwargs.buffer_capacity", "env.kwargs.beta", "env.kwargs.is_rainy", "learner",
    "learner.name", "learner.alpha", "learner.gamma", "learner.init", "learner.leaf_alpha", "learner.joint_levels",
    "learner.share_tables", "learner.joint_context", "learner.rule", "learner.epsilon", "learner.epsilon.start",
    "learner.epsilon.end", "learner.epsilon.decay_steps", "budget", "budget.steps", "budget.sim_time", "eval",
    "eval.every", "eval.horizon", "eval.polled", "logger.tensorboard", "checkpoint.every", "checkpoint.every_s",
    "checkpoint.keep",
    "neural", "neural.hidden",
]
VALUES = [
    "0", "1", "-1", "2", "3", "0.5", "1e309", "-1e309", ".nan", ".inf", "-.inf", "true", "false", "null", "~", "",
    "abc", "[]", "[1, 2]", "{}", "{a: 1}", "'1'", "coop", "maxq", "flat_q", "rule", "fcfs", "taxi", "trash", "agv",
    "neural", "tabular", "mean", "multiset", "fast", "slow", "100000000000000000000000", "[", "{a: [}", "'",
    "!!python/object:os.system ls", "1e3", "1.5e3", "1e3.5", "-1e3", "1e999999999", "1e-999999999",
]

keys = st.one_of(
    st.sampled_from(KNOWN),
    st.text("abcdefghijklmnopqrstuvwxyz_.", min_size=1, max_size=20),
    st.builds(lambda k, x: f"{k}.{x}", st.sampled_from(KNOWN), st.text("abcxyz_", min_size=1, max_size=6)),
)
values = st.one_of(
    st.sampled_from(VALUES),
    st.integers(-(10**6), 10**6).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.text(max_size=12),
)
overrides = st.lists(st.builds(lambda k, v: f"{k}={v}", keys, values), max_size=4)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from(FILES), items=overrides)
def test_random_overrides_validate_or_raise_config_error(name, items):
    try:
        cfg = load_config(CONFIGS / name, items)
    except ConfigError as e:
        msg = str(e)
        assert msg and "\n" not in msg and "Traceback" not in msg
        return
    again = validate(load_yaml(dump_config(cfg)))  # the resolved config.yaml loads back, read as runs read it
    assert again == cfg


@pytest.mark.parametrize("item", ["=1", "a..b=1", "seed", ".seed=1", "seed.=1"])
def test_malformed_overrides_are_config_errors(item):
    with pytest.raises(ConfigError):
        load_config(CONFIGS / "taxi_maxq.yaml", [item])


def test_a_string_that_reads_as_a_number_is_written_quoted():
    """The loader reads ``1e3`` as a number, so the dumper quotes the string "1e3": a run's
    config.yaml reads back as it was written (``--resume`` compares it)."""
    cfg = load_config(CONFIGS / "agv_fcfs.yaml")
    cfg.env.kwargs.update(note="1e3", scale=1e3)
    assert load_yaml(dump_config(cfg))["env"]["kwargs"] == cfg.env.kwargs
