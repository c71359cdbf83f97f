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
from deepmaxq.learners.multi import Team, maxq_team


def build_agent(cfg: RunConfig, rng: np.random.Generator):
    """The learner (or team of learners) a config names, exploring with draws from ``rng``."""
    dom = get_domain(cfg.env.id)
    lc = cfg.learner
    n = dom.n_agents(cfg.env.kwargs)
    eps = EpsilonSchedule(**lc.epsilon.model_dump())
    common = dict(alpha=lc.alpha, gamma=lc.gamma, epsilon=eps, init=lc.init)
    if lc.name == "flat_q":
        actions = dom.actions(cfg.env.kwargs)
        if n == 1 and dom.name == "taxi":
            return FlatQ(actions, rng=rng, **common)
        return Team([FlatQ(actions, rng=r, **common) for r in rng.spawn(n)])
    hierarchy = dom.hierarchy(cfg.env.kwargs)
    if lc.name in ("coop", "selfish"):
        return maxq_team(
            hierarchy,
            n,
            kind=lc.name,
            joint_levels=lc.joint_levels,
            share_tables=lc.share_tables,
            joint_context=lc.joint_context,
            leaf_alpha=lc.leaf_alpha,
            rng=rng,
            **common,
        )
    if cfg.mode == "neural":
        from deepmaxq.learners.neural_maxq import build_neural_maxq

        agent = build_neural_maxq(hierarchy, neural=cfg.neural, seed=cfg.seed, rng=rng, **common)
    else:
        agent = MaxQQ(hierarchy, rng=rng, leaf_alpha=lc.leaf_alpha, **common)
    return agent if dom.name == "taxi" else Team([agent])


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
    if out.exists() and not out.is_dir():
        raise RunDirError(f"run directory {str(out)!r} exists and is not a directory")
    if out.exists() and any(out.iterdir()):
        raise RunDirError(f"run directory {str(out)!r} exists and is not empty")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RunDirError(f"cannot create run directory {str(out)!r}: {e.strerror}") from None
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
    if cfg.learner.name == "rule":
        return _write_summary(run_dir, cfg, {"primitive_steps": 0, "wall_s": 0.0, "eval": dom.run_rule(cfg)})
    rng = np.random.default_rng(cfg.seed)
    agent = build_agent(cfg, rng)
    driver = dom.make_driver(cfg.env.kwargs, agent, cfg.seed)
    logger = _Logger(run_dir, cfg.logger.tensorboard)
    budget = float(getattr(cfg.budget, dom.budget_key))
    every = float(cfg.eval.every)
    ckpt_every = float(cfg.checkpoint.every) if cfg.checkpoint.every else None
    show = sys.stderr.isatty() if progress is None else progress
    bar = tqdm(total=budget, disable=not show, unit=dom.budget_key, desc=f"{cfg.env.id}/{cfg.learner.name}")
    t0 = time.perf_counter()
    eval_wall = 0.0
    driver.reset(seed=cfg.seed)
    done = 0.0  # budget units spent (primitive steps or simulated seconds)
    steps = episodes = 0
    next_eval, next_ckpt = every, ckpt_every
    last_eval = None
    while done < budget:
        units, ended = driver.step()
        done += units
        steps += 1
        episodes += ended
        if done >= next_eval or done >= budget:
            next_eval += every
            te = time.perf_counter()
            with greedy(agent):
                last_eval = dom.evaluate(agent, cfg.env.kwargs, cfg)
            eval_wall += time.perf_counter() - te
            row = {dom.budget_key: done, "episodes": episodes, "wall_s": time.perf_counter() - t0, **last_eval}
            row["charts/values_stored"] = agent.num_values()
            if hasattr(driver, "online"):
                row.update(driver.online())
            if hasattr(agent, "metrics"):
                row.update(agent.metrics())
            logger.log(int(done), row)
            bar.set_postfix({k: round(v, 3) for k, v in last_eval.items() if isinstance(v, float)})
        if next_ckpt is not None and done >= next_ckpt and done < budget:
            next_ckpt += ckpt_every
            checkpoint.save(run_dir, int(done), {"done": done, "agent": agent.state_dict()}, cfg.checkpoint.keep)
        if steps % 1000 == 0:
            bar.update(done - bar.n)
    bar.update(budget - bar.n)
    bar.close()
    logger.close()
    wall = time.perf_counter() - t0
    checkpoint.save(run_dir, int(done), {"done": done, "agent": agent.state_dict()}, cfg.checkpoint.keep)
    return _write_summary(
        run_dir,
        cfg,
        {
            "primitive_steps": steps if dom.budget_key == "steps" else driver.primitive_steps,
            dom.budget_key: done,
            "episodes": episodes,
            "wall_s": wall,
            "train_steps_per_s": steps / max(wall - eval_wall, 1e-9),
            "values_stored": agent.num_values(),
            "eval": last_eval,
        },
    )


def _write_summary(run_dir: Path, cfg: RunConfig, body: dict) -> dict:
    summary = {"env": cfg.env.id, "learner": cfg.learner.name, "mode": cfg.mode, "seed": cfg.seed, **body}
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


def trace(run_dir: str | Path, seed: int = 0) -> str:
    """The greedy hierarchical policy from a start state as an indented trace (Fig. 6)."""
    agent = load(run_dir)
    cfg = agent.config
    if not all(isinstance(a, MaxQQ) for a in getattr(agent, "agents", [agent])):
        raise RunDirError(f"{str(run_dir)!r} is a flat learner: it has no hierarchy to trace")
    return "\n".join(get_domain(cfg.env.id).trace(agent, cfg.env.kwargs, seed))
