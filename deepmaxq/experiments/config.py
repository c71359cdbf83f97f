"""Typed run configs: YAML files plus ``key=value`` overrides, validated before anything runs.

Sections follow TorchRL's example scripts: ``env``, ``learner``, ``neural``, ``budget``,
``eval``, ``logger``, ``checkpoint``. Every field is checked (unknown keys, wrong types,
out-of-range values) and a failure is a :class:`~deepmaxq.errors.ConfigError` whose one-line
message names the field and what is allowed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from deepmaxq.errors import ConfigError


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class EpsilonConfig(_Strict):
    """Epsilon-greedy inside every task: ``end + (start - end) exp(-t / decay_steps)``,
    ``t`` = decisions that task node has made."""

    start: float = Field(1.0, ge=0.0, le=1.0)
    end: float = Field(0.0, ge=0.0, le=1.0)
    decay_steps: float = Field(100.0, gt=0.0)


class EnvConfig(_Strict):
    """Which environment (a registered domain name) and its keyword arguments."""

    id: str
    kwargs: dict[str, Any] = Field(default_factory=dict)


class LearnerConfig(_Strict):
    """The learner and its tabular hyper-parameters.

    name: ``maxq`` (single-agent MAXQ-Q), ``flat_q``, ``coop`` / ``selfish`` (multi-agent
        MAXQ), ``rule`` (a fixed dispatching rule; no learning).
    alpha: learning rate; gamma: discount per primitive step (continuous-time domains use
        ``exp(-beta tau)`` from the environment instead).
    leaf_alpha: ``mean``: learn each primitive's V(a, s) as the sample mean of its rewards
        (see ``MaxQQ``); default: ``alpha`` like every other table.
    init: value of a table entry never updated (optimism drives exploration).
    init_tilde: that of a C~ entry of a task with a pseudo-reward (default ``init``; tabular).
    root_average: None, or the rate of the per-entry exponential average of the root's
        completion values that the greedy policy reads (evaluation only; tabular; see ``MaxQQ``).
    joint_levels: levels below the root whose completion functions are joint (coop only).
    share_tables: one table set for all homogeneous agents (not in the paper).
    joint_context: how the others' subtasks key a joint completion value: ``multiset``
        (sorted; exact for homogeneous agents), ``ordered`` (the paper's Eq. 2 literally) or
        ``same`` (how many others run the Q node's own subtask; tabular only).
    rule: the dispatching rule's name when ``name: rule``.
    """

    name: Literal["maxq", "flat_q", "coop", "selfish", "rule"]
    alpha: float = Field(0.25, gt=0.0, le=1.0)
    leaf_alpha: Literal["mean"] | None = None
    gamma: float = Field(1.0, ge=0.0, le=1.0)
    init: float = 0.0
    init_tilde: float | None = None
    root_average: float | None = Field(None, gt=0.0, le=1.0)
    epsilon: EpsilonConfig = Field(default_factory=EpsilonConfig)
    joint_levels: int = Field(1, ge=0, le=2)
    share_tables: bool = False
    joint_context: Literal["multiset", "ordered", "same"] = "multiset"
    rule: str | None = None


class BudgetConfig(_Strict):
    """How long to train: primitive steps (Taxi, trash) or simulated seconds (AGV)."""

    steps: int | None = Field(None, gt=0)
    sim_time: float | None = Field(None, gt=0.0)

    @model_validator(mode="after")
    def _one(self):
        if (self.steps is None) == (self.sim_time is None):
            raise ValueError("give exactly one of budget.steps or budget.sim_time")
        return self


class EvalConfig(_Strict):
    """Greedy evaluation: every ``every`` budget units during training, and at the end."""

    every: float = Field(5000, gt=0)
    horizon: float | None = Field(None, gt=0.0)  # AGV: simulated seconds per evaluation
    polled: bool = False


class LoggerConfig(_Strict):
    """Logging: TensorBoard events in the run's ``tb/`` (metrics.jsonl is always written)."""

    tensorboard: bool = True


class CheckpointConfig(_Strict):
    """Checkpoints: every ``every`` budget units (None: only at the end), the newest ``keep`` kept."""

    every: float | None = Field(None, gt=0)  # budget units between checkpoints (None: only at the end)
    keep: int = Field(2, ge=1)


class RunConfig(_Strict):
    """A whole run: with its seed, it determines the run's results exactly."""

    seed: int = Field(0, ge=0)
    mode: Literal["tabular", "neural"] = "tabular"
    env: EnvConfig
    learner: LearnerConfig
    neural: dict[str, Any] = Field(default_factory=dict)
    budget: BudgetConfig
    eval: EvalConfig = Field(default_factory=EvalConfig)
    logger: LoggerConfig = Field(default_factory=LoggerConfig)
    checkpoint: CheckpointConfig = Field(default_factory=CheckpointConfig)


def _format_error(e: ValidationError) -> str:
    err = e.errors()[0]
    where = ".".join(str(p) for p in err["loc"]) or "config"
    kind = err["type"]
    if kind == "extra_forbidden":
        return f"unknown config key {where!r}"
    if kind == "missing":
        return f"config key {where!r} is required"
    msg = err["msg"].replace("Value error, ", "")
    got = err.get("input")
    return f"config key {where!r}: {msg}" + (f" (got {got!r})" if not isinstance(got, dict) else "")


def split_override(item: str, what: str = "key=value") -> tuple[str, str]:
    """``"learner.alpha=0.5"`` -> ``("learner.alpha", "0.5")``, or a ConfigError."""
    if "=" not in item:
        raise ConfigError(f"override {item!r} is not {what}")
    key, raw = item.split("=", 1)
    if not key or any(not p for p in key.split(".")):
        raise ConfigError(f"override {item!r}: empty key")
    return key, raw


def parse_overrides(overrides: list[str]) -> dict:
    """``["learner.alpha=0.5", "seed=3"]`` -> nested dict; values parsed as YAML scalars."""
    out: dict = {}
    for item in overrides:
        key, raw = split_override(item)
        try:
            value = yaml.safe_load(raw) if raw != "" else ""
        except yaml.YAMLError:
            value = raw
        node = out
        parts = key.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override {item!r} conflicts with another override")
        node[parts[-1]] = value
    return out


def merge(base: dict, extra: dict) -> dict:
    """``base`` updated with ``extra``, nested sections merged key by key."""
    out = dict(base)
    for k, v in extra.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def read_yaml(path: str | Path) -> dict:
    """A config file's sections (ConfigError if missing, not YAML, or not a mapping)."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"config file {str(p)!r} does not exist")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        raise ConfigError(f"config file {str(p)!r} is not valid YAML{where}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config file {str(p)!r} must hold a mapping of sections")
    return data


def load_config(path: str | Path | None = None, overrides: list[str] | None = None, data: dict | None = None) -> RunConfig:
    """Read, merge overrides into, and validate a run config."""
    raw = data if data is not None else read_yaml(path)
    raw = merge(raw, parse_overrides(overrides or []))
    return validate(raw)


def validate(raw: dict) -> RunConfig:
    """A raw config dict as a :class:`RunConfig`, schema- and domain-checked (ConfigError naming the field)."""
    try:
        cfg = RunConfig.model_validate(raw)
    except ValidationError as e:
        raise ConfigError(_format_error(e)) from None
    from deepmaxq.experiments.domains import check_config  # domain-specific checks

    check_config(cfg)
    return cfg


def dump_config(cfg: RunConfig) -> str:
    """The resolved config as YAML (a run's ``config.yaml``)."""
    return yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False)
