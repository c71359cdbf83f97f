"""Typed run configs: YAML files plus ``key=value`` overrides, validated before anything runs.

Sections follow TorchRL's example scripts: ``env``, ``learner``, ``neural``, ``budget``,
``eval``, ``logger``, ``checkpoint``. Every field is checked (unknown keys, wrong types,
out-of-range values) and a failure is a :class:`~deepmaxq.errors.ConfigError` whose one-line
message names the field and what is allowed.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from deepmaxq.domain import EVAL_SEED
from deepmaxq.errors import ConfigError
from deepmaxq.learners.maxq import EpsilonSchedule


class _Loader(yaml.SafeLoader):
    """PyYAML's SafeLoader (YAML 1.1) reading scientific notation as YAML 1.2 does: ``1e3``,
    ``1e-1`` and ``1.5e3`` (no dot, or no exponent sign) are numbers, not strings, in every
    section -- ``env.kwargs`` a domain parses included -- and every ``key=value`` override;
    anything else reads as in YAML 1.1. ``!file PATH``: :func:`_file`."""

    base = Path(".")  # where ``!file`` paths start (load_yaml sets it)


_SCIENTIFIC = ("tag:yaml.org,2002:float", re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+$"), list("-+0123456789."))
_Loader.add_implicit_resolver(*_SCIENTIFIC)


def _file(loader: _Loader, node: yaml.Node) -> str:
    """``!file PATH``: the text of that file (relative to the config file's directory; to the
    working directory in an override), so that a run's config.yaml holds the text itself."""
    name = loader.construct_scalar(node)
    path = Path(name).expanduser()
    path = path if path.is_absolute() else loader.base / path
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"!file {name!r} (line {node.start_mark.line + 1}): cannot read {str(path)!r} "
                          f"({getattr(e, 'strerror', None) or e})") from None


_Loader.add_constructor("!file", _file)


def load_yaml(text: str, base: str | Path | None = None) -> Any:
    """YAML text as Python values, scientific notation a number (:class:`_Loader`); ``!file``
    paths relative to ``base`` (default: the working directory)."""
    loader = _Loader(text)
    loader.base = Path(base) if base is not None else Path.cwd()
    try:
        return loader.get_single_data()
    finally:
        loader.dispose()


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class EpsilonConfig(_Strict):
    """Epsilon-greedy inside every task: ``end + (start - end) exp(-t / decay_steps)``,
    ``t`` = decisions that task node has made. The defaults are ``EpsilonSchedule``'s, so a
    config and ``maxq_team`` / ``MaxQQ`` left at their defaults explore alike."""

    start: float = Field(EpsilonSchedule.start, ge=0.0, le=1.0)
    end: float = Field(EpsilonSchedule.end, ge=0.0, le=1.0)
    decay_steps: float = Field(EpsilonSchedule.decay_steps, gt=0.0)


class EnvConfig(_Strict):
    """Which environment (a registered domain name) and its keyword arguments."""

    id: str
    kwargs: dict[str, Any] = Field(default_factory=dict)


class _LearnerConfig(_Strict):
    """What every learner has: the learning rate ``alpha``, the discount ``gamma`` per
    primitive step (continuous-time domains use ``exp(-beta tau)`` from the env instead), the
    value ``init`` of a never-updated entry (optimism drives exploration) and ``epsilon``."""

    alpha: float = Field(0.25, gt=0.0, le=1.0)
    gamma: float = Field(1.0, ge=0.0, le=1.0)
    init: float = 0.0
    epsilon: EpsilonConfig = Field(default_factory=EpsilonConfig)


class MaxQConfig(_LearnerConfig):
    """``name: maxq``: single-agent MAXQ-Q (Dietterich 2000).

    leaf_alpha: ``mean``: learn each primitive's V(a, s) as the sample mean of its rewards
        (see ``MaxQQ``); default: ``alpha`` like every other table. Tabular only.
    init_tilde: value of a never-updated C~ entry of a task with a pseudo-reward (default
        ``init``), or ``pseudo_reward``: the largest pseudo-reward the task has paid so far
        (derived from the hierarchy, not fitted). Tabular only.
    root_average: None, or the rate of the per-entry exponential average of the root's
        completion values that the greedy policy reads (evaluation only; tabular only).
    planning: replayed updates per training step from a model of the moves (Dyna; see
        ``TabularBackend``); 0: none. Tabular only.
    episode_end: ``interrupt``: where the episode ends with the root's own termination, a
        subtask whose own termination does not hold takes no sample; ``all``: it ends too
        (see ``MaxQQ``).
    all_goals: each primitive step of a parameterised task also updates its other parameter
        values (all-goals updating, see ``MaxQQ``); default: on in tabular mode, off in neural.
    """

    name: Literal["maxq"]
    leaf_alpha: Literal["mean"] | None = None
    init_tilde: float | Literal["pseudo_reward"] | None = None
    root_average: float | None = Field(None, gt=0.0, le=1.0)
    planning: int = Field(0, ge=0)
    episode_end: Literal["interrupt", "all"] = "interrupt"
    all_goals: bool | None = None


class SelfishConfig(MaxQConfig):
    """``name: selfish``: one MAXQ-Q learner per agent, no knowledge of the others.
    share_tables: one table set for all homogeneous agents (not in the paper); in neural mode
        one set of networks, one optimiser and one replay buffer for all of them."""

    name: Literal["selfish"]  # type: ignore[assignment]
    share_tables: bool = False


class CoopConfig(SelfishConfig):
    """``name: coop``: cooperative multi-agent MAXQ (the paper's Sec. 3).

    joint_levels: levels below the root whose completion functions are joint.
    joint_context: how the others' subtasks key a joint completion value: ``multiset``
        (sorted; exact for homogeneous agents), ``ordered`` (the paper's Eq. 2 literally) or
        ``same`` (how many others run the Q node's own subtask) or ``counts``
        (one count per subtask: the multiset's information as k numbers, a neural input
        whose width does not grow with the team).
    joint_init: what a joint entry never updated holds: ``marginal`` (default) its Q node's
        value over every context seen, capped at ``init``; ``init`` the paper's tables (see
        ``MaxQQ``). Tabular only.
    joint_residual: the joint completions also learn what a child earns in the others'
        context, so V + C^j is the joint value (see ``MaxQQ``). Tabular only.
    """

    name: Literal["coop"]  # type: ignore[assignment]
    joint_levels: int = Field(1, ge=0, le=2)
    joint_context: Literal["multiset", "ordered", "same", "counts"] = "multiset"
    joint_init: Literal["marginal", "init"] | None = None
    joint_residual: bool = False


class FlatQConfig(_LearnerConfig):
    """``name: flat_q``: flat Q-learning over primitive actions (one learner per agent)."""

    name: Literal["flat_q"]


class RuleConfig(_Strict):
    """``name: rule``: a fixed policy of the domain's (``rule``: its name); no learning."""

    name: Literal["rule"]
    rule: str


#: The ``learner:`` section: one schema per learner, chosen by ``name``, so that an option a
#: learner does not have (``joint_levels`` on ``maxq``) is an error, not ignored.
LearnerConfig = Annotated[
    Union[MaxQConfig, SelfishConfig, CoopConfig, FlatQConfig, RuleConfig], Field(discriminator="name")
]

#: Options only the tabular mode has, with the value that means "not used".
TABULAR_ONLY = {"leaf_alpha": None, "init_tilde": None, "root_average": None, "planning": 0, "joint_init": None,
                "joint_residual": False}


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
    """Greedy evaluation: every ``every`` budget units during training, and at the end.

    The default evaluation (a domain may have its own) runs ``episodes`` episodes (None: 100),
    episode i reset with seed ``seed + i``, each for at most ``horizon`` budget units (default
    1,000); a domain's own evaluation says what ``episodes`` counts there and its None (AGV:
    independent runs on their own arrival streams, default 1). ``polled``: re-choose from the
    root at every step (Dietterich's polled execution), in every domain's evaluation
    (``Domain.greedy_evaluation``) and in the agent ``deepmaxq.load`` returns."""

    every: float = Field(5000, gt=0)
    horizon: float | None = Field(None, gt=0.0)
    episodes: int | None = Field(None, ge=1)
    seed: int = Field(EVAL_SEED, ge=0)
    polled: bool = False


class LoggerConfig(_Strict):
    """Logging: TensorBoard events in the run's ``tb/`` (metrics.jsonl is always written)."""

    tensorboard: bool = True


class CheckpointConfig(_Strict):
    """Checkpoints: every ``every`` budget units and every ``every_s`` seconds of wall time
    (None: not on that clock), and at the end; the newest ``keep`` kept. A wall-time checkpoint
    changes nothing in the run's results: a resume from any step equals the run never stopped."""

    every: float | None = Field(None, gt=0)  # budget units between checkpoints
    every_s: float | None = Field(300.0, gt=0)  # seconds of wall time between checkpoints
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


LEARNERS = ("maxq", "coop", "selfish", "flat_q", "rule")


def _format_error(e: ValidationError) -> str:
    err = e.errors()[0]
    loc = list(err["loc"])
    kind = err["type"]
    learner = None
    if loc[:1] == ["learner"] and len(loc) > 1 and loc[1] in LEARNERS:
        learner = loc.pop(1)  # the union's tag: the learner's name, not a key
    where = ".".join(str(p) for p in loc) or "config"
    if kind in ("union_tag_invalid", "union_tag_not_found"):
        got = err["input"].get("name") if isinstance(err.get("input"), dict) else None
        return f"config key 'learner.name': must be one of {', '.join(LEARNERS)}" + (f" (got {got!r})" if got else "")
    if kind == "extra_forbidden":
        return f"unknown config key {where!r}" + (f" for learner {learner}" if learner else "")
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
            value = load_yaml(raw) if raw != "" else ""
        except ConfigError as e:  # a !file that cannot be read
            raise ConfigError(f"override {item!r}: {e}") from None
        except yaml.YAMLError as e:
            if raw.lstrip().startswith("!"):  # a tag is no plain text: !file [a, b]
                raise ConfigError(f"override {item!r}: {getattr(e, 'problem', None) or e}") from None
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
    if p.is_dir():
        if (p / "config.yaml").is_file() and (p / "summary.json").is_file():
            raise ConfigError(f"config file {str(p)!r} is a finished run's directory, not a YAML file "
                              f"(its config: {p / 'config.yaml'})")
        if (p / "config.yaml").is_file():
            raise ConfigError(f"config file {str(p)!r} is a run directory, not a YAML file; "
                              f"to continue that run: deepmaxq train --resume {p}")
        raise ConfigError(f"config file {str(p)!r} is a directory, not a YAML file")
    if not p.is_file():
        raise ConfigError(f"config file {str(p)!r} does not exist")
    try:
        data = load_yaml(p.read_text(encoding="utf-8"), base=p.parent)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        raise ConfigError(f"config file {str(p)!r} is not valid YAML{where}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"config file {str(p)!r} is not UTF-8 text") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config file {str(p)!r} must hold a mapping of sections")
    return data


def load_config(path: str | Path | None = None, overrides: list[str] | None = None, data: dict | None = None) -> RunConfig:
    """Read, merge overrides into, and validate a run config. An override ``~key`` removes
    ``key`` (e.g. ``learner.name=selfish ~learner.joint_levels`` turns a coop config selfish)."""
    raw = data if data is not None else read_yaml(path)
    overrides = list(overrides or [])
    for item in (o for o in overrides if o.startswith("~")):
        raw = _without(raw, item[1:].split("."), item)
    raw = merge(raw, parse_overrides([o for o in overrides if not o.startswith("~")]))
    return validate(raw)


def _without(raw: dict, parts: list[str], item: str) -> dict:
    """``raw`` without the nested key ``parts`` (ConfigError if it is not there)."""
    if not all(parts):
        raise ConfigError(f"override {item!r}: empty key")
    node = raw.get(parts[0]) if isinstance(raw, dict) else None
    if node is None and parts[0] not in raw:
        raise ConfigError(f"override {item!r}: the config has no key {'.'.join(parts)!r} to remove")
    out = dict(raw)
    if len(parts) == 1:
        del out[parts[0]]
    elif isinstance(node, dict):
        out[parts[0]] = _without(node, parts[1:], item)
    else:
        raise ConfigError(f"override {item!r}: the config has no key {'.'.join(parts)!r} to remove")
    return out


def validate(raw: dict) -> RunConfig:
    """A raw config dict as a :class:`RunConfig`, schema- and domain-checked (ConfigError naming the field)."""
    try:
        cfg = RunConfig.model_validate(raw)
    except ValidationError as e:
        raise ConfigError(_format_error(e)) from None
    from deepmaxq.experiments.checks import check_config  # the checks that need the domain

    check_config(cfg)
    return cfg


def saved_config(path: Path) -> dict | None:
    """A run's ``config.yaml`` read through today's schema, as a dict (``model_dump(mode="json")``):
    a run saved before a key with a default existed reads that default. None where the file is
    missing or its keys are no longer valid."""
    try:
        return load_config(path).model_dump(mode="json")
    except (ConfigError, OSError):
        return None


def config_diff(a: dict, b: dict, skip: tuple[str, ...] = (), prefix: str = "") -> list[str]:
    """The dotted keys whose values differ between two config dicts (``model_dump(mode="json")``),
    except those in ``skip`` (e.g. ``("seed",)``): what makes two runs other runs."""
    out = []
    for k in sorted(set(a) | set(b)):
        name, x, y = f"{prefix}{k}", a.get(k), b.get(k)
        if name in skip:
            continue
        if isinstance(x, dict) and isinstance(y, dict):
            out += config_diff(x, y, skip, name + ".")
        elif x != y:
            out.append(name)
    return out


class _Dumper(yaml.SafeDumper):
    """Multi-line strings (a map in ``env.kwargs``) as ``|`` blocks, as a user writes them, not
    as one quoted line with blank lines between the rows (PyYAML still quotes a text whose lines
    end in spaces or hold tabs: a block could not keep them)."""


_Dumper.add_implicit_resolver(*_SCIENTIFIC)  # so that the string "1e3" is written quoted, and reads back a string
_Dumper.add_representer(str, lambda d, s: d.represent_scalar("tag:yaml.org,2002:str", s, style="|" if "\n" in s else None))


def dump_config(cfg: RunConfig) -> str:
    """The resolved config as YAML (a run's ``config.yaml``)."""
    return yaml.dump(cfg.model_dump(mode="json"), Dumper=_Dumper, sort_keys=False, allow_unicode=True)
