"""``train(config) -> summary``: one run, fully described by its resolved config and seed.

A run directory holds ``config.yaml`` (resolved), ``metrics.jsonl`` (one line per greedy
evaluation: the learning curve), TensorBoard events (``tb/``), checkpoints and
``summary.json``. The CLI, the scripts and the sweep runners all call :func:`train`.
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from deepmaxq.errors import RunDirError
from deepmaxq.experiments import checkpoint
from deepmaxq.experiments.config import RunConfig, dump_config, load_config
from deepmaxq.experiments.domains import get_domain
from deepmaxq.learners.flat_q import FlatQ
from deepmaxq.learners.maxq import EpsilonSchedule, MaxQQ


def build_agent(cfg: RunConfig, rng: np.random.Generator):
    """The learner a config names, with its exploration drawn from ``rng``."""
    dom = get_domain(cfg.env.id)
    lc = cfg.learner
    eps = EpsilonSchedule(**lc.epsilon.model_dump())
    common = dict(alpha=lc.alpha, gamma=lc.gamma, epsilon=eps, rng=rng, init=lc.init)
    if lc.name == "flat_q":
        return FlatQ(dom.actions(cfg.env.kwargs), **common)
    hierarchy = dom.hierarchy(cfg.env.kwargs)
    if cfg.mode == "neural":
        from deepmaxq.learners.neural_maxq import build_neural_maxq

        return build_neural_maxq(hierarchy, neural=cfg.neural, seed=cfg.seed, **common)
    return MaxQQ(hierarchy, **common)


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

    def __init__(self, run_dir: Path, tensorboard: bool):
        self.metrics = open(run_dir / "metrics.jsonl", "a")
        self.tb = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self.tb = SummaryWriter(str(run_dir / "tb"))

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
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{cfg.env.id}__{cfg.learner.name}__{cfg.mode}__seed{cfg.seed}__{stamp}"


def prepare_run_dir(out: Path) -> Path:
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise RunDirError(f"run directory {str(out)!r} exists and is not empty")
    out.mkdir(parents=True, exist_ok=True)
    return out


def train(cfg: RunConfig, out: Path | None = None, progress: bool | None = None) -> dict:
    """Train the learner a config names and write its run directory; returns the summary."""
    run_dir = prepare_run_dir(out or default_run_dir(cfg))
    try:
        return _train(cfg, run_dir, progress)
    except BaseException:
        if not (run_dir / "summary.json").exists() and not checkpoint.checkpoints(run_dir):
            shutil.rmtree(run_dir, ignore_errors=True)  # nothing worth keeping was written
        raise


def _train(cfg: RunConfig, run_dir: Path, progress: bool | None) -> dict:
    from tqdm import tqdm

    (run_dir / "config.yaml").write_text(dump_config(cfg))
    dom = get_domain(cfg.env.id)
    rng = np.random.default_rng(cfg.seed)
    agent = build_agent(cfg, rng)
    env = dom.make_env(cfg.env.kwargs, cfg.seed)
    logger = _Logger(run_dir, cfg.logger.tensorboard)
    budget = int(cfg.budget.steps)
    every = int(cfg.eval.every)
    ckpt_every = int(cfg.checkpoint.every) if cfg.checkpoint.every else None
    show = sys.stderr.isatty() if progress is None else progress
    bar = tqdm(total=budget, disable=not show, unit="step", desc=f"{cfg.env.id}/{cfg.learner.name}")
    t0 = time.perf_counter()
    eval_wall = 0.0
    obs, _ = env.reset(seed=cfg.seed)
    agent.reset()
    episodes = 0
    last_eval = None
    for step in range(1, budget + 1):
        a = agent.act(obs)
        obs, r, term, trunc, _ = env.step(a)
        agent.observe(r, obs, term, trunc)
        if term or trunc:
            episodes += 1
            obs, _ = env.reset()
            agent.reset()
        if step % every == 0 or step == budget:
            te = time.perf_counter()
            with greedy(agent):
                last_eval = dom.evaluate(agent, cfg.env.kwargs, cfg)
            eval_wall += time.perf_counter() - te
            row = {"step": step, "episodes": episodes, "wall_s": time.perf_counter() - t0, **last_eval}
            row["charts/values_stored"] = agent.num_values()
            if hasattr(agent, "metrics"):
                row.update(agent.metrics())
            logger.log(step, row)
            bar.set_postfix({k: round(v, 3) for k, v in last_eval.items() if isinstance(v, float)})
        if ckpt_every and step % ckpt_every == 0 and step != budget:
            checkpoint.save(run_dir, step, {"step": step, "agent": agent.state_dict()}, cfg.checkpoint.keep)
        if step % 1000 == 0:
            bar.update(1000)
    bar.update(budget - bar.n)
    bar.close()
    logger.close()
    wall = time.perf_counter() - t0
    checkpoint.save(run_dir, budget, {"step": budget, "agent": agent.state_dict()}, cfg.checkpoint.keep)
    summary = {
        "env": cfg.env.id,
        "learner": cfg.learner.name,
        "mode": cfg.mode,
        "seed": cfg.seed,
        "primitive_steps": budget,
        "episodes": episodes,
        "wall_s": wall,
        "train_steps_per_s": budget / max(wall - eval_wall, 1e-9),
        "values_stored": agent.num_values(),
        "eval": last_eval,
    }
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


# --------------------------------------------------------------------------- reading runs


def read_run_config(run_dir: Path) -> RunConfig:
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RunDirError(f"{str(run_dir)!r} is not a directory")
    if not (run_dir / "config.yaml").is_file():
        raise RunDirError(f"{str(run_dir)!r} is not a deepmaxq run (no config.yaml)")
    return load_config(run_dir / "config.yaml")


def load(run_dir: str | Path):
    """The trained agent of a run, greedy (``training = False``), with ``reset``/``act``."""
    cfg = read_run_config(Path(run_dir))
    agent = build_agent(cfg, np.random.default_rng(cfg.seed))
    state, _ = checkpoint.load_latest(Path(run_dir))
    agent.load_state_dict(state["agent"])
    agent.training = False
    agent.config = cfg
    return agent


def evaluate(run_dir: str | Path) -> dict:
    agent = load(run_dir)
    cfg = agent.config
    return get_domain(cfg.env.id).evaluate(agent, cfg.env.kwargs, cfg)


def trace(run_dir: str | Path, seed: int = 0, max_steps: int = 200) -> str:
    """The greedy hierarchical policy from a start state as an indented trace (Fig. 6)."""
    agent = load(run_dir)
    cfg = agent.config
    dom = get_domain(cfg.env.id)
    if not isinstance(agent, MaxQQ):
        raise RunDirError(f"{str(run_dir)!r} is a flat learner: it has no hierarchy to trace")
    env = dom.make_env(cfg.env.kwargs, seed)
    obs, _ = env.reset(seed=seed)
    lines = [f"start: {dom.describe_state(obs)}"]
    agent.reset()
    agent.trace = []
    ret = 0.0
    for _ in range(max_steps):
        obs, r, term, trunc, _ = env.step(agent.act(obs))
        agent.observe(r, obs, term, trunc)
        ret += r
        if term or trunc:
            break
    lines += format_trace(agent.trace)
    lines.append(f"end: return {ret:g}" + ("" if term else " (not finished)"))
    return "\n".join(lines)


def format_trace(events: list) -> list[str]:
    """Indent subtasks by depth; runs of one primitive are folded ("North x3")."""
    out: list[str] = []
    run_name, run_depth, count = None, 0, 0

    def flush():
        if run_name is not None:
            out.append("  " * run_depth + run_name + (f" x{count}" if count > 1 else ""))

    for kind, depth, name in events:
        if kind == "act" and name == run_name and depth == run_depth:
            count += 1
            continue
        flush()
        run_name = None
        if kind == "act":
            run_name, run_depth, count = name, depth, 1
        elif kind == "enter":
            out.append("  " * depth + name)
    flush()
    return out

