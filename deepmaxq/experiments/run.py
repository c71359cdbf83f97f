"""``train(config) -> summary``: one run, fully described by its resolved config and seed.

A run directory holds ``config.yaml`` (resolved), ``metrics.jsonl`` (one line per greedy
evaluation: the learning curve), TensorBoard events (``tb/``), checkpoints and
``summary.json``. The CLI, the scripts and the sweep runners all call :func:`train`.

Every checkpoint holds what the next step depends on (learner, episode in progress, env via
its driver's ``state_dict``, loop counters, the metrics.jsonl offset), so :func:`resume`
after SIGINT/SIGTERM (saved at that step) or SIGKILL (the last checkpoint: every
``checkpoint.every`` budget units and every ``checkpoint.every_s`` wall seconds; before the
first one, from step 0) ends with the same summary and metrics rows (wall-clock keys apart)
as a run never stopped.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

import gymnasium as gym

from deepmaxq.domain import _close, get_domain
from deepmaxq.errors import CheckpointError, ConfigError, DivergenceError, RunDirError
from deepmaxq.experiments import checkpoint
from deepmaxq.experiments.checks import check_env, check_hierarchy
from deepmaxq.experiments.config import RunConfig, config_diff, dump_config, load_config, validate
from deepmaxq.experiments.drivers import make_driver, plain
from deepmaxq.learners.flat_q import FlatQ
from deepmaxq.learners.maxq import EpsilonSchedule, MaxQQ
from deepmaxq.learners.multi import Team, maxq_team
from deepmaxq.values.features import derived_features


def build_agent(cfg: RunConfig, rng: np.random.Generator):
    """The learner (or team of learners) a config names, exploring with draws from ``rng``: one
    learner on a gymnasium env, a :class:`Team` on a PettingZoo one."""
    dom = get_domain(cfg.env.id)
    kw = dom.parse_kwargs(cfg.env.kwargs)
    lc = cfg.learner
    n = dom.agents(kw)
    env = dom.make_env(kw)
    check_env(dom, env)
    team = not isinstance(env, gym.Env)
    obs_space, act_space = _spaces(env)
    _close(env)
    eps = EpsilonSchedule(**lc.epsilon.model_dump())
    common = dict(alpha=lc.alpha, gamma=lc.gamma, epsilon=eps, init=lc.init)
    if lc.name == "flat_q":
        actions = list(range(int(act_space.n)))
        return Team([FlatQ(actions, rng=r, **common) for r in rng.spawn(n)]) if team else FlatQ(actions, rng=rng, **common)
    hierarchy = dom.hierarchy(kw)
    check_hierarchy(dom, hierarchy, act_space)
    levels = lc.joint_levels if lc.name == "coop" else 0
    joint_context = getattr(lc, "joint_context", "multiset")
    features = None
    if cfg.mode == "neural":
        from deepmaxq.learners.neural_config import neural_config

        features = dom.features(hierarchy, kw, levels) if dom.features else derived_features(
            hierarchy, obs_space, joint_levels=levels, n_others=n - 1,
            joint_context=joint_context, crossed=neural_config(cfg.neural).features == "crossed")
    if lc.name in ("coop", "selfish"):
        extra = dict(mode="neural", features=features, neural=cfg.neural, seed=cfg.seed) if cfg.mode == "neural" else {}
        return maxq_team(
            hierarchy,
            n,
            kind=lc.name,
            joint_levels=levels,
            share_tables=lc.share_tables,
            joint_context=joint_context,
            joint_init=getattr(lc, "joint_init", None),
            joint_residual=getattr(lc, "joint_residual", False),
            leaf_alpha=lc.leaf_alpha,
            init_tilde=lc.init_tilde,
            root_average=lc.root_average,
            planning=lc.planning,
            episode_end=lc.episode_end,
            all_goals=lc.all_goals,
            rng=rng,
            **extra,
            **common,
        )
    # all_goals None: the learner's own default for its mode (MaxQQ on, NeuralMaxQ off)
    ends = dict(episode_end=lc.episode_end, **({} if lc.all_goals is None else {"all_goals": lc.all_goals}))
    if cfg.mode == "neural":
        from deepmaxq.learners.neural_maxq import build_neural_maxq

        agent = build_neural_maxq(hierarchy, encoder=features, neural=cfg.neural, seed=cfg.seed, rng=rng,
                                  **ends, **common)
    else:
        agent = MaxQQ(hierarchy, rng=rng, leaf_alpha=lc.leaf_alpha, init_tilde=lc.init_tilde,
                      root_average=lc.root_average, planning=lc.planning, **ends, **common)
    return Team([agent]) if team else agent


def _spaces(env) -> tuple:
    """(observation space, action space) of a gymnasium env, or of a PettingZoo env's first agent."""
    if isinstance(env, gym.Env):
        return env.observation_space, env.action_space
    first = env.possible_agents[0]
    return env.observation_space(first), env.action_space(first)


@contextmanager
def greedy(agent):
    """Evaluate without learning, then put the agent's episode back as it was."""
    saved, was = agent.episode_state(), agent.training
    agent.training = False
    try:
        yield agent
    finally:
        agent.training = was
        agent.set_episode_state(saved)


class _Logger:
    """metrics.jsonl plus TensorBoard scalars under stable tags (charts/, eval/)."""

    def __init__(self, run_dir: Path, tensorboard: bool, purge_step: int | None = None):
        self.metrics = open(run_dir / "metrics.jsonl", "a")
        self.tb = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self.tb = SummaryWriter(str(run_dir / "tb"), purge_step=purge_step)

    def log(self, step: int, row: dict) -> None:
        self.metrics.write(json.dumps(row) + "\n")
        self.metrics.flush()
        if self.tb is not None:
            for k, v in row.items():
                if isinstance(v, (int, float)) and k != "step":
                    self.tb.add_scalar(k if "/" in k else f"eval/{k}", v, step)

    def close(self) -> None:
        self.metrics.close()
        if self.tb is not None:
            self.tb.close()


def default_run_dir(cfg: RunConfig) -> Path:
    """``runs/<env>__<learner>__<mode>__seed<k>__<time>``."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{cfg.env.id}__{cfg.learner.name}__{cfg.mode}__seed{cfg.seed}__{stamp}"


def prepare_run_dir(out: Path) -> Path:
    """Create the run directory (RunDirError if it exists and is not empty, or cannot be made)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise RunDirError(f"run directory {str(out)!r} exists and is not a directory")
    if out.exists() and any(out.iterdir()):
        if (out / "summary.json").is_file():
            raise RunDirError(f"run directory {str(out)!r} holds a finished run: give another --out (or remove it)")
        if (out / "config.yaml").is_file():  # stopped, or failed (a user's env raising mid-run)
            raise RunDirError(f"run directory {str(out)!r} holds an unfinished run: continue it with deepmaxq train "
                              f"--resume {out}, or remove it to train it again")
        raise RunDirError(f"run directory {str(out)!r} exists and is not empty")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RunDirError(f"cannot create run directory {str(out)!r}: {e.strerror}") from None
    return out


class Interrupted(KeyboardInterrupt):
    """SIGINT / SIGTERM during :func:`train`: a checkpoint was saved at ``path``; the run
    continues with ``deepmaxq train --resume RUN_DIR``."""

    def __init__(self, signum: int, path: Path, run_dir: Path):
        super().__init__(f"interrupted by signal {signum}; checkpoint saved to {path}")
        self.signum, self.path, self.run_dir = signum, path, run_dir


#: Fault injection for the resume tests: ``"KIND@UNITS"`` (KIND: sigint, sigterm, sigkill or
#: crash) fires once the run has spent UNITS budget units. Also read from $DEEPMAXQ_FAULT.
FAULT_ENV = "DEEPMAXQ_FAULT"


def _parse_fault(fault: str | None):
    fault = fault if fault is not None else os.environ.get(FAULT_ENV)
    if not fault:
        return None
    kind, _, at = fault.partition("@")
    if kind not in ("sigint", "sigterm", "sigkill", "crash"):
        raise ValueError(f"{FAULT_ENV}: unknown fault {kind!r}")
    return kind, float(at)


def _fire(kind: str) -> None:
    if kind == "crash":
        raise RuntimeError("injected crash (DEEPMAXQ_FAULT)")
    os.kill(os.getpid(), {"sigint": signal.SIGINT, "sigterm": signal.SIGTERM, "sigkill": signal.SIGKILL}[kind])


def train(cfg: RunConfig, out: Path | None = None, progress: bool | None = None, *, fault: str | None = None) -> dict:
    """Train the learner a config names and write its run directory; returns the summary.

    SIGINT / SIGTERM save a checkpoint and raise :class:`Interrupted`; :func:`resume`
    continues from the newest valid checkpoint to the same result as a run never stopped.
    """
    run_dir = prepare_run_dir(out or default_run_dir(cfg))
    started: list[bool] = []  # set once the first step is taken
    try:
        (run_dir / "config.yaml").write_text(dump_config(cfg), encoding="utf-8")
        return _train(cfg, run_dir, progress, None, _parse_fault(fault), started)
    except BaseException:
        # failing before the first step (the env or the learner could not be built) leaves
        # nothing; once training started, config.yaml stays, so that --resume can continue the
        # run (from its last checkpoint, or from step 0 with that config if it has none)
        if not started and not (run_dir / "summary.json").exists() and not checkpoint.checkpoints(run_dir):
            shutil.rmtree(run_dir, ignore_errors=True)
        raise


def resume(run_dir: str | Path, progress: bool | None = None, *, fault: str | None = None, report=None) -> dict:
    """Continue a run from its newest checkpoint that verifies (a corrupt or truncated newer
    one is reported through ``report(message)``, default stderr, and set aside as
    ``*.corrupt``); the summary equals that of the run never stopped. A run stopped before
    its first checkpoint starts again from step 0 with its saved config (reported too)."""
    run_dir = Path(run_dir)
    cfg = read_run_config(run_dir)
    if (run_dir / "summary.json").exists():
        raise RunDirError(f"run {str(run_dir)!r} is already complete (summary.json exists)")
    if cfg.learner.name == "rule":
        raise RunDirError(f"run {str(run_dir)!r} evaluates a fixed rule: there is nothing to resume; train it again")
    report = report or (lambda msg: print(f"deepmaxq: warning: {msg}", file=sys.stderr))

    def from_step_0(why: str) -> dict:
        report(f"run {str(run_dir)!r} {why}: starting it from step 0 with its saved config")
        (run_dir / "metrics.jsonl").unlink(missing_ok=True)  # what the stopped attempt wrote
        shutil.rmtree(run_dir / "tb", ignore_errors=True)
        for stale in [*run_dir.glob("checkpoint-*.pt.tmp"), *checkpoint.checkpoints(run_dir)]:
            stale.unlink()
        return _train(cfg, run_dir, progress, None, _parse_fault(fault))

    if not checkpoint.checkpoints(run_dir):
        return from_step_0("has no checkpoint")
    state, path, skipped = checkpoint.load_latest(run_dir, with_skipped=True)
    for bad, err in skipped:
        bad.replace(bad.with_name(bad.name + ".corrupt"))
        report(f"{err}; set aside as {bad.name}.corrupt, resuming from {path.name}")
    if "resume" not in state:
        raise CheckpointError(f"checkpoint {path} holds no resume state (written by an older deepmaxq)")
    metrics = run_dir / "metrics.jsonl"
    if (metrics.stat().st_size if metrics.exists() else 0) < state["resume"]["metrics_bytes"]:
        return from_step_0(f"has lost learning-curve rows written before {path.name} (metrics.jsonl is shorter)")
    saved = state["resume"].get("config")  # absent in checkpoints of older deepmaxq versions
    if saved is not None:  # read through today's schema, as config.yaml is (defaults filled in alike)
        try:
            saved = validate(saved).model_dump(mode="json")
        except ConfigError:
            pass  # keys no longer valid: compared as stored, so the difference is named
    if saved is not None and (changed := config_diff(saved, cfg.model_dump(mode="json"))):
        raise RunDirError(f"run {str(run_dir)!r}: config.yaml differs from the config its checkpoint was trained with "
                          f"({', '.join(changed)}); a resumed run continues the run it was: put config.yaml back, "
                          "or train a new run with the change")
    unit = get_domain(cfg.env.id).budget
    print(f"deepmaxq: resuming {str(run_dir)!r} from {path.name} ({float(state['done']):g} of "
          f"{float(getattr(cfg.budget, unit)):g} {unit})", file=sys.stderr)
    return _train(cfg, run_dir, progress, state, _parse_fault(fault))


def _epsilons(agent) -> dict:
    """``charts/epsilon/<task>``: the exploration rate each composite task of a MAXQ learner
    takes at its next decision (a team: agent 0's); nothing for other learners."""
    a = getattr(agent, "agents", [agent])[0]
    eps, decisions, nodes = getattr(a, "epsilon", None), getattr(a, "decisions", None), getattr(a, "nodes", None)
    if not isinstance(a, MaxQQ) or not callable(eps) or decisions is None or nodes is None:
        return {}
    return {f"charts/epsilon/{n.name}": float(eps(decisions[i])) for i, n in enumerate(nodes) if not n.primitive}


#: Keys of a metrics row that depend on the wall clock (everything else is the same in a
#: resumed run as in one never stopped).
WALL_KEYS = ("wall_s", "charts/steps_per_s")


def _train(cfg: RunConfig, run_dir: Path, progress: bool | None, resumed: dict | None = None, fault=None,
           started: list | None = None) -> dict:
    from tqdm import tqdm

    dom = get_domain(cfg.env.id)
    kw = dom.parse_kwargs(cfg.env.kwargs)
    if cfg.learner.name == "rule":
        return _write_summary(run_dir, cfg, {"primitive_steps": 0, "wall_s": 0.0, "values_stored": 0,
                                             "eval": dom.rules[cfg.learner.rule](kw, cfg)})
    rng = np.random.default_rng(cfg.seed)
    agent = build_agent(cfg, rng)
    driver = make_driver(dom.make_env(kw), agent, dom)
    budget = float(getattr(cfg.budget, dom.budget))
    every = float(cfg.eval.every)
    ckpt_every = float(cfg.checkpoint.every) if cfg.checkpoint.every else None
    ckpt_every_s = cfg.checkpoint.every_s
    # the training episodes finished since the last evaluation: their count, summed returns
    # (undiscounted; a team's mean over agents) and summed primitive steps
    window = {"episodes": 0, "return": 0.0, "steps": 0}
    if resumed is None:
        driver.reset(seed=cfg.seed)
        # budget units spent (primitive steps or simulated seconds), decision rounds, episodes;
        # the episode in progress: its return so far and the primitive step it started at
        loop = {"done": 0.0, "steps": 0, "episodes": 0, "next_eval": every, "next_ckpt": ckpt_every, "last_eval": None,
                "ep_return": 0.0, "ep_start": 0, "window": dict(window)}
        wall0 = eval_wall = 0.0
        purge = None
    else:
        r = resumed["resume"]
        agent.load_state_dict(resumed["agent"])
        agent.set_episode_state(r["episode"])
        driver.load_state_dict(r["driver"], seed=cfg.seed + int(r["loop"]["episodes"]) + 1)
        loop = {"ep_return": 0.0, "ep_start": driver.primitive_steps, "window": dict(window), **r["loop"]}
        wall0, eval_wall = float(r["wall_s"]), float(r["eval_wall_s"])
        metrics = run_dir / "metrics.jsonl"
        if metrics.exists() and metrics.stat().st_size > r["metrics_bytes"]:
            os.truncate(metrics, r["metrics_bytes"])  # rows written after the checkpoint
        purge = int(loop["done"]) + 1  # TensorBoard drops events logged after the checkpoint
    logger = _Logger(run_dir, cfg.logger.tensorboard, purge_step=purge)
    show = sys.stderr.isatty() if progress is None else progress
    bar = tqdm(
        total=int(budget), initial=int(loop["done"]), disable=not show, unit=dom.budget,  # whole units on the bar
        desc=f"{cfg.env.id}/{cfg.learner.name}"
    )
    t0 = last_save = time.perf_counter()
    done, steps, episodes = loop["done"], loop["steps"], loop["episodes"]
    next_eval, next_ckpt, last_eval = loop["next_eval"], loop["next_ckpt"], loop["last_eval"]
    ep_return, ep_start, window = loop["ep_return"], loop["ep_start"], dict(loop["window"])
    mark_done, mark_t = done, t0  # budget units and wall clock at the end of the last evaluation

    def save() -> Path:
        """Everything the next step depends on: learner, episode in progress, env, counters."""
        nonlocal last_save
        check_finite()
        state = {
            "done": done,
            "agent": agent.state_dict(),
            "resume": {
                "episode": plain(agent.episode_state()),
                "driver": driver.state_dict(),
                "loop": {
                    "done": done,
                    "steps": steps,
                    "episodes": episodes,
                    "next_eval": next_eval,
                    "next_ckpt": next_ckpt,
                    "last_eval": last_eval,
                    "ep_return": ep_return,
                    "ep_start": ep_start,
                    "window": dict(window),
                },
                "config": cfg.model_dump(mode="json"),  # resume refuses a config.yaml edited since
                "metrics_bytes": logger.metrics.tell(),
                "wall_s": wall0 + time.perf_counter() - t0,
                "eval_wall_s": eval_wall,
            },
        }
        path = checkpoint.save(run_dir, int(done), state, cfg.checkpoint.keep)
        last_save = time.perf_counter()
        return path

    def check_finite() -> None:
        """A neural learner's losses (``losses/*`` in its metrics) must be finite: a NaN / inf
        stops the run before it reaches a checkpoint, so the newest one on disk is good."""
        bad = sorted(k for k, v in agent.metrics().items() if k.startswith("losses/") and not math.isfinite(v))
        if bad:
            good = checkpoint.checkpoints(run_dir)
            raise DivergenceError(
                f"non-finite loss ({', '.join(bad)}) at {dom.budget} {done:g}; the last good checkpoint is "
                + (f"{good[-1]}" if good else "none (the run diverged before its first checkpoint)")
            )

    stop: list[int] = []
    handlers = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            handlers[sig] = signal.signal(sig, lambda signum, frame: stop.append(signum))
    if started is not None:
        started.append(True)
    try:
        while done < budget:
            units, ended = driver.step()
            done += units
            steps += 1
            ep_return += driver.last_reward
            if ended:
                episodes += 1
                window["episodes"] += 1
                window["return"] += ep_return
                window["steps"] += driver.primitive_steps - ep_start
                ep_return, ep_start = 0.0, driver.primitive_steps
            if done >= next_eval or done >= budget:
                next_eval += every
                te = time.perf_counter()
                check_finite()
                with greedy(agent):
                    last_eval = dom.greedy_evaluation(agent, kw, cfg)
                eval_wall += time.perf_counter() - te
                row = {dom.budget: done, "episodes": episodes, "wall_s": wall0 + time.perf_counter() - t0, **last_eval}
                row["charts/values_stored"] = agent.num_values()
                if window["episodes"]:
                    row["charts/episode_return"] = window["return"] / window["episodes"]
                    row["charts/episode_steps"] = window["steps"] / window["episodes"]
                row["charts/steps_per_s"] = (done - mark_done) / max(te - mark_t, 1e-9)
                row.update(_epsilons(agent))
                if dom.train_metrics is not None:
                    row.update(dom.train_metrics(driver.env.unwrapped))
                row.update(agent.metrics())
                logger.log(int(done), row)
                bar.set_postfix({k: round(v, 3) for k, v in last_eval.items() if isinstance(v, float)})
                window = {"episodes": 0, "return": 0.0, "steps": 0}
                mark_done, mark_t = done, time.perf_counter()
            if next_ckpt is not None and done >= next_ckpt and done < budget:
                next_ckpt += ckpt_every
                save()
            elif (ckpt_every_s is not None and not steps & 127 and done < budget
                  and time.perf_counter() - last_save >= ckpt_every_s):
                save()  # by wall time (the clock read every 128 steps): a kill loses at most ~every_s
            if steps % 1000 == 0:
                bar.update(int(done) - bar.n)
            if fault is not None and done >= fault[1]:
                kind, fault = fault[0], None
                _fire(kind)
            if stop:
                path = save()
                raise Interrupted(stop[0], path, run_dir)
        bar.update(int(budget) - bar.n)
        bar.close()
        wall = wall0 + time.perf_counter() - t0
        save()
    finally:
        for sig, h in handlers.items():
            signal.signal(sig, h)
        logger.close()
    return _write_summary(
        run_dir,
        cfg,
        {
            "primitive_steps": steps if dom.budget == "steps" else driver.primitive_steps,
            dom.budget: done,
            "episodes": episodes,
            "wall_s": wall,
            "train_steps_per_s": steps / max(wall - eval_wall, 1e-9),
            "values_stored": agent.num_values(),
            **({"device": _device(cfg)} if cfg.mode == "neural" else {}),
            "eval": last_eval,
        },
    )


def _write_summary(run_dir: Path, cfg: RunConfig, body: dict) -> dict:
    summary = {"env": cfg.env.id, "learner": cfg.learner.name, "mode": cfg.mode, "seed": cfg.seed, **body}
    tmp = run_dir / "summary.json.tmp"  # then renamed: a kill never leaves half a summary, which would count as finished
    tmp.write_text(json.dumps(summary, indent=2) + "\n")
    os.replace(tmp, run_dir / "summary.json")
    return summary


# --------------------------------------------------------------------------- reading runs


def read_run_config(run_dir: Path) -> RunConfig:
    """The resolved config of a run directory (:class:`RunDirError` if it is not a run)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RunDirError(f"{str(run_dir)!r} is not a directory")
    if not (run_dir / "config.yaml").is_file():
        if (run_dir / "sweep.json").is_file():
            raise RunDirError(f"{str(run_dir)!r} is a sweep directory, not a run: its runs are the directories in it "
                              "(the same deepmaxq sweep command again finishes them)")
        raise RunDirError(f"{str(run_dir)!r} is not a deepmaxq run (no config.yaml)")
    return load_config(run_dir / "config.yaml")


def _device(cfg: RunConfig) -> str:
    """The torch device a neural run's networks live on (``auto`` resolved)."""
    from deepmaxq.learners.neural_config import resolve_device

    return resolve_device(cfg.neural.get("device", "cpu"))


def load(run_dir: str | Path):
    """The trained agent of a run, greedy (``training = False``; ``polled`` as its config's
    ``eval.polled``): a plain policy, ``reset()`` then ``act(obs)`` at every step (a
    :class:`Team` takes one observation per agent, or a PettingZoo dict). Its config is ``agent.config``. A neural run trained on CUDA loads on
    the CPU where this machine has no CUDA device (said on stderr)."""
    cfg = read_run_config(Path(run_dir))
    if cfg.mode == "neural" and str(cfg.neural.get("device", "cpu")).startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            print(f"deepmaxq: warning: run {str(run_dir)!r} was trained on {cfg.neural['device']}; this machine has "
                  "no CUDA device: loading it on the CPU", file=sys.stderr)
            cfg.neural = {**cfg.neural, "device": "cpu"}
    if cfg.learner.name == "rule":
        raise RunDirError(f"run {str(run_dir)!r} evaluates a fixed rule: it has no trained agent to load or trace "
                          "(its score is summary.json's eval; deepmaxq eval scores the rule again)")
    agent = build_agent(cfg, np.random.default_rng(cfg.seed))
    state, _ = checkpoint.load_latest(Path(run_dir))
    agent.load_state_dict(state["agent"])
    agent.training = False
    agent.polled = cfg.eval.polled  # it acts as the run's evaluations did
    agent.config = cfg
    return agent


def evaluate(run_dir: str | Path) -> dict:
    """Greedy evaluation of a run's trained agent: the summary's ``eval`` dict (what ``deepmaxq eval`` prints).
    A rule run's rule is scored again."""
    cfg = read_run_config(Path(run_dir))
    dom = get_domain(cfg.env.id)
    kw = dom.parse_kwargs(cfg.env.kwargs)
    if cfg.learner.name == "rule":
        return dom.rules[cfg.learner.rule](kw, cfg)
    return dom.greedy_evaluation(load(run_dir), kw, cfg)


def trace(run_dir: str | Path, seed: int = 0) -> str:
    """The greedy hierarchical policy from a start state as an indented trace (Fig. 6)."""
    if seed < 0:
        raise ConfigError(f"trace: --seed must be >= 0 (got {seed})")
    agent = load(run_dir)
    cfg = agent.config
    if not all(isinstance(a, MaxQQ) for a in getattr(agent, "agents", [agent])):
        raise RunDirError(f"{str(run_dir)!r} is a flat learner: it has no hierarchy to trace")
    dom = get_domain(cfg.env.id)
    return "\n".join(dom.greedy_trace(agent, dom.parse_kwargs(cfg.env.kwargs), seed))
