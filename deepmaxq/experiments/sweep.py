"""Sweeps: the grid configs x override values x seeds, each point one :func:`run.train` run.

    deepmaxq sweep configs/taxi_maxq.yaml configs/taxi_flat_q.yaml --seeds 5 learner.alpha=0.5,1.0

Every run gets its own directory ``<sweep>/<config>__<overrides>__seed<k>/`` (only override
keys with more than one value go into the name; single values apply to every run). The
whole grid is resolved and validated before anything starts. A run whose ``summary.json``
exists is skipped (its ``config.yaml`` must be the config it would run now, else the sweep
refuses to start, as it does when a finished run of the same group, another seed, holds
another config); a directory without one is an unfinished run: resumed from its newest
checkpoint when its config is the one it would run now (run again from nothing on Ray),
else the sweep refuses to start. So a sweep that was stopped and is started again finishes
every run exactly once, and never removes a run it would not make. A run that fails leaves
its traceback in ``<run>/error.txt``.

A run is fully described by its resolved config (seed included), which is what the workers
receive: the summaries are the same whichever backend or worker runs them.

Backends: ``process`` (a local ``ProcessPoolExecutor``, spawn start method; ``workers=1``
runs in this process, one run after another) and ``ray`` (one Ray task per run, 1 CPU each,
on a local instance or the cluster at ``address``).
"""

from __future__ import annotations

import itertools
import json
import re
import shutil
import sys
import time
import traceback
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from deepmaxq.errors import ConfigError, DeepMaxQError, RunDirError
from deepmaxq.experiments.config import config_diff, load_config, saved_config, split_override, validate

SEED_RE = re.compile(r"__seed(\d+)$")
ERROR_FILE = "error.txt"  # a failed run's traceback, in its run directory


class SweepError(DeepMaxQError):
    """Some runs of a sweep failed (the others finished and were written)."""


@dataclass(frozen=True)
class Job:
    """One point of the grid: its run-directory name and its resolved config (a dict)."""

    name: str
    config: dict  # RunConfig.model_dump(mode="json"): the run is fully described by it
    out: str
    resume: bool = False  # an unfinished run of this config: continue it from its checkpoint

    @property
    def group(self) -> str:
        """The run name without its seed: runs that differ only in seed form one group."""
        return SEED_RE.sub("", self.name)


@dataclass
class SweepResult:
    """What a sweep did: every run's summary (run name -> summary), and which ran, were skipped or failed."""
    out: Path
    summaries: dict[str, dict] = field(default_factory=dict)  # run name -> summary
    skipped: list[str] = field(default_factory=list)
    ran: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)  # run name -> error line
    wall_s: float = 0.0


# --------------------------------------------------------------------------- the grid


def parse_grid(items: list[str]) -> list[tuple[str, list[str]]]:
    """``["learner.alpha=0.5,1.0", "budget.steps=1000"]`` -> ``[(key, [values...]), ...]``.

    Values split on the commas outside brackets, so a list or mapping is one value
    (``part_mix=[0.5,0.5]``) and several are several points (``part_mix=[0.5,0.5],[0.2,0.8]``).
    """
    grid: list[tuple[str, list[str]]] = []
    seen = set()
    for item in items:
        key, raw = split_override(item, "key=value[,value...]")
        if key == "seed":
            raise ConfigError("give the seeds with --seeds N [--seed-start S], not a seed= override")
        if key in seen:
            raise ConfigError(f"override key {key!r} given twice")
        seen.add(key)
        values = _split_values(raw)
        if any(v == "" for v in values):
            raise ConfigError(f"override {item!r}: empty value")
        if len(set(values)) != len(values):
            raise ConfigError(f"override {item!r}: a value given twice (each is a point of the grid)")
        grid.append((key, values))
    return grid


def _split_values(raw: str) -> list[str]:
    """``"a,[1,2], {x: 3}"`` -> ``["a", "[1,2]", "{x: 3}"]``: commas at bracket depth 0 only
    (quotes are not read: a comma inside them splits too)."""
    values, depth, start = [], 0, 0
    for i, ch in enumerate(raw):
        depth += (ch in "[{") - (ch in "]}")
        if depth < 0:
            break
        if ch == "," and depth == 0:
            values.append(raw[start:i].strip())
            start = i + 1
    if depth != 0:
        raise ConfigError(f"grid values {raw!r}: unbalanced brackets")
    return values + [raw[start:].strip()]


def _safe(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9._+-]", "-", s)


def plan(
    configs: list[str | Path | tuple[str | Path, list[str]]],
    seeds: int | list[int],
    grid: list[str] | None = None,
    out: str | Path | None = None,
) -> tuple[Path, list[Job]]:
    """Resolve and validate every run of the sweep (raises ConfigError before anything runs).

    A config is a path, or ``(path, ["key=value", ...])``: that config with its own fixed
    overrides (applied before the grid's; they name its runs: ``agv_flat__env.kwargs.n_agvs-1``).
    """
    if not configs:
        raise ConfigError("a sweep needs at least one config")
    seed_list = list(range(seeds)) if isinstance(seeds, int) else list(seeds)
    if not seed_list:
        raise ConfigError("--seeds must be at least 1")
    if any(s < 0 for s in seed_list):
        raise ConfigError(f"seeds are non-negative (--seed-start): got {min(seed_list)}")
    removed = [x for x in grid or [] if x.startswith("~")]  # ~key: removed from every run's config
    axes = parse_grid([x for x in grid or [] if not x.startswith("~")])
    entries = [(c[0], list(c[1])) if isinstance(c, (tuple, list)) else (c, []) for c in configs]
    for _, extra in entries:
        for x in extra:
            if "=" not in x:
                raise ConfigError(f"override {x!r} is not key=value")
    stems = ["__".join([Path(c).stem, *[_safe(x.replace("=", "-", 1)) for x in extra]]) for c, extra in entries]
    if len(set(stems)) != len(stems):
        raise ConfigError(f"two configs of the sweep have the same name: {stems}")
    out = Path(out) if out else Path("runs") / ("sweep__" + "+".join(Path(c).stem for c, _ in entries))
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {str(out)!r} is a file, not a directory")
    if (out / "config.yaml").is_file():
        raise ConfigError(f"--out {str(out)!r} is a run directory: a sweep writes its runs into a directory of its own")
    named = [k for k, vs in axes if len(vs) > 1]  # only varying keys name the run
    jobs = []
    for (path, extra), stem in zip(entries, stems):
        for combo in itertools.product(*[vs for _, vs in axes]):
            overrides = extra + removed + [f"{k}={v}" for (k, _), v in zip(axes, combo)]
            tag = [_safe(f"{k}-{v}") for (k, _), v in zip(axes, combo) if k in named]
            for seed in seed_list:
                try:
                    cfg = load_config(path, overrides + [f"seed={seed}"])
                except ConfigError as e:
                    raise ConfigError(_learner_hint(str(e), named)) from None
                name = "__".join([stem, *tag, f"seed{seed}"])
                jobs.append(Job(name, cfg.model_dump(mode="json"), str(out / name)))
    return out, jobs


def _learner_hint(message: str, named: list[str]) -> str:
    """A grid over the learner (or mode) keeps the first learner's other keys, which another
    learner may not take: say that such a comparison is two configs."""
    if any(k in ("learner.name", "mode") for k in named):
        return (f"{message} (a grid value of learner.name or mode keeps the config's other learner "
                "keys; compare learners as configs of their own: deepmaxq sweep A.yaml B.yaml)")
    return message


def _same_config(saved: Path, want: dict) -> bool:
    """Whether a run's ``config.yaml`` is the config ``want``, both read through today's schema
    (:func:`saved_config`: one whose keys are no longer valid is not)."""
    have = saved_config(saved)
    return have is not None and have == validate(want).model_dump(mode="json")


def _check_existing(jobs: list[Job], resumable: bool = True) -> tuple[list[Job], list[Job], list[Path]]:
    """(finished, to run, unfinished dirs to remove). A finished run of another config, or of
    the same group with another config, is an error, as is an unfinished directory that holds
    another config or files that are not a run's: the sweep removes nothing it would not make.
    An unfinished run of this config is resumed (``resumable``) or removed and run again."""
    done, todo, stale = [], [], []
    for job in jobs:
        d = Path(job.out)
        if (d / "summary.json").is_file():
            if not _same_config(d / "config.yaml", job.config):
                raise RunDirError(
                    f"run {str(d)!r} was made with a different config than this sweep's; "
                    "give the sweep another --out (or remove that run)"
                )
            done.append(job)
        elif d.is_dir() and not [p for p in d.iterdir() if p.name != ERROR_FILE]:  # empty, or a failure's report only
            todo.append(job)
        elif d.exists():
            if not _same_config(d / "config.yaml", job.config):
                raise RunDirError(
                    f"{str(d)!r} is an unfinished run of another config (or not a run at all); the sweep would "
                    "remove it: give the sweep another --out, or finish it with deepmaxq train --resume, or remove it"
                )
            if resumable:
                job = Job(job.name, job.config, job.out, resume=True)
            else:
                stale.append(d)
            todo.append(job)
        else:
            todo.append(job)
    _check_groups(jobs)
    return done, todo, stale


def _check_groups(jobs: list[Job]) -> None:
    """A finished run beside the sweep's, of one of its groups with another seed, must hold the
    group's config but for the seed: ``compare`` averages a group's runs as seeds of one config."""
    planned = {Path(j.out) for j in jobs}
    for job in {j.group: j for j in jobs}.values():
        out = Path(job.out).parent
        for d in out.glob(f"{job.group}__seed*") if out.is_dir() else ():
            if d in planned or not SEED_RE.search(d.name) or SEED_RE.sub("", d.name) != job.group:
                continue
            if (d / "summary.json").is_file() and (d / "config.yaml").is_file():
                have = saved_config(d / "config.yaml") or {}  # unreadable: other in every key
                if changed := config_diff(have, validate(job.config).model_dump(mode="json"), skip=("seed",)):
                    raise RunDirError(
                        f"run {str(d)!r} is of group {job.group!r} but differs from this sweep's config in "
                        f"{', '.join(changed[:5])}: compare would average them as seeds of one config; give the "
                        "sweep another --out"
                    )


# --------------------------------------------------------------------------- running one job


@contextmanager
def _one_thread():
    """Every run single-threaded in torch, wherever it runs (same numbers in-process and in a worker)."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


def run_job(job: Job) -> tuple[str, dict, float]:
    """Train (or resume) one grid point in its run directory: (name, summary, wall seconds)."""
    from deepmaxq.experiments.run import resume, train

    t0 = time.perf_counter()
    (Path(job.out) / ERROR_FILE).unlink(missing_ok=True)  # an earlier attempt's
    with _one_thread():
        if job.resume:
            summary = resume(Path(job.out), progress=False)
        else:
            summary = train(validate(job.config), Path(job.out), progress=False)
    return job.name, summary, time.perf_counter() - t0


def _pack_run(job: Job) -> tuple[str, dict, float, bytes]:
    """Ray task body: train in a scratch directory on whatever node, ship the run dir back as a tar."""
    import io
    import tarfile
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        local = Job(job.name, job.config, str(Path(tmp) / job.name))
        name, summary, wall = run_job(local)
        buf = io.BytesIO()
        with tarfile.open(fileobj=buf, mode="w:gz") as tar:
            tar.add(local.out, arcname=job.name)
    return name, summary, wall, buf.getvalue()


def _unpack_run(out: Path, blob: bytes) -> None:
    import io
    import tarfile

    with tarfile.open(fileobj=io.BytesIO(blob), mode="r:gz") as tar:
        tar.extractall(out, filter="data")


# --------------------------------------------------------------------------- backends


def _status_line(name: str, summary: dict, wall: float) -> str:
    ev = summary.get("eval") or {}
    nums = [f"{k}={v:.4g}" for k, v in ev.items() if isinstance(v, (int, float)) and not isinstance(v, bool)][:4]
    return f"done {name} in {wall:.1f}s  " + " ".join(nums)


def _worker_init() -> None:
    """Runs in each fresh (spawned) worker before numpy or torch load: one BLAS/OpenMP thread
    per worker, so W workers use W cores and do not oversubscribe them."""
    import os

    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")


def _run_process(jobs, workers, on_done, on_fail):
    workers = min(workers, len(jobs))
    if workers <= 1:
        for job in jobs:
            try:
                on_done(*run_job(job))
            except Exception as e:  # as in the pool: report it, go on with the others
                on_fail(job, e)
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"), initializer=_worker_init)
    try:
        with _sigterm_raises():
            futures = {pool.submit(run_job, job): job for job in jobs}
            for fut in as_completed(futures):
                try:
                    on_done(*fut.result())
                except BrokenProcessPool:  # a worker was killed (Ctrl-C, kill, out of memory)
                    raise SweepError(
                        "a worker process died (interrupted, killed or out of memory); "
                        "run the same sweep again to finish the runs that did not"
                    ) from None
                except Exception as e:  # a run's own error: report it, go on with the others
                    on_fail(futures[fut], e)
    except BaseException:
        _stop_workers(pool)
        raise
    pool.shutdown()


class Terminated(KeyboardInterrupt):
    """SIGTERM while a sweep's pool runs: handled as Ctrl-C is (the workers stopped, the same
    sweep again finishes the runs); ``signum`` gives the exit status 128 + signum."""

    def __init__(self, signum: int):
        super().__init__(f"terminated by signal {signum}")
        self.signum = signum


@contextmanager
def _sigterm_raises():
    """SIGTERM (a plain ``kill``) raises :class:`Terminated` in this process while the pool runs,
    so the sweep stops its workers on the way out; by default it would die at once and leave them."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise Terminated(signum)

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def _stop_workers(pool) -> None:
    """End the pool's workers now and drop the runs not started. Left alone, a worker finishes
    its run and then the ones already queued to it, orphaned once the sweep is gone. A killed
    run has no summary.json, so the next sweep runs it again."""
    for proc in list((pool._processes or {}).values()):  # CPython keeps its workers there
        proc.kill()
    pool.shutdown(wait=False, cancel_futures=True)


def ray_available() -> bool:
    """Whether Ray is installed (the ``ray`` extra)."""
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def _run_ray(jobs, workers, address, out, on_done, on_fail):
    try:
        import ray
    except ImportError:
        raise ConfigError("the ray backend needs Ray: pip install 'deepmaxq[ray]'") from None
    started = False
    if not ray.is_initialized():
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=max(workers, 1), include_dashboard=False, log_to_driver=False)
        started = True
    try:
        task = ray.remote(num_cpus=1, max_retries=0)(_pack_run)
        refs = {task.remote(job): job for job in jobs}
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1)
            job = refs.pop(ready[0])
            try:
                name, summary, wall, blob = ray.get(ready[0])
            except Exception as e:
                on_fail(job, getattr(e, "cause", None) or e)
                continue
            shutil.rmtree(job.out, ignore_errors=True)
            _unpack_run(out, blob)
            on_done(name, summary, wall)
    finally:
        if started:
            ray.shutdown()


# --------------------------------------------------------------------------- the sweep


def _check_importable(jobs: list[Job]) -> None:
    """Workers are fresh processes: a domain registered only in this one is unknown there."""
    from deepmaxq.domain import in_process_only

    for job in jobs:
        env_id = job.config["env"]["id"]
        if in_process_only(env_id):
            raise ConfigError(
                f"config key 'env.id': {env_id!r} is registered in this process only (register_domain), so the "
                "sweep's worker processes cannot find it: use an entry point or env.id 'package.module:factory', "
                "or --workers 1"
            )


def sweep(
    configs: list[str | Path | tuple[str | Path, list[str]]],
    seeds: int | list[int] = 1,
    grid: list[str] | None = None,
    out: str | Path | None = None,
    workers: int = 1,
    backend: str = "process",
    address: str | None = None,
    progress: bool | None = None,
    log: Callable[[str], None] | None = None,
) -> SweepResult:
    """Run (or finish) a sweep; returns every run's summary, finished earlier or now."""
    if backend not in ("process", "ray"):
        raise ConfigError(f"unknown backend {backend!r} (process or ray)")
    if workers < 1:
        raise ConfigError("--workers must be at least 1")
    if address is not None and backend != "ray":
        raise ConfigError("--address is the Ray cluster's: it needs --backend ray")
    if backend == "ray" and not ray_available():
        raise ConfigError("the ray backend needs Ray: pip install 'deepmaxq[ray]'")
    out, jobs = plan(configs, seeds, grid, out)
    if workers > 1 or backend == "ray":
        _check_importable(jobs)
    done, todo, stale = _check_existing(jobs, resumable=backend == "process")
    from tqdm import tqdm

    res = SweepResult(out=out)
    out.mkdir(parents=True, exist_ok=True)
    _record(out, configs, seeds, grid, jobs)
    for job in done:
        res.summaries[job.name] = json.loads((Path(job.out) / "summary.json").read_text())
        res.skipped.append(job.name)
    for d in stale:  # stopped half-way, on a backend that cannot resume it: start it again from nothing
        shutil.rmtree(d)
    show = sys.stderr.isatty() if progress is None else progress
    bar = tqdm(total=len(jobs), initial=len(done), disable=not show, unit="run", desc=f"sweep {out.name}", file=sys.stderr)

    def say(msg: str) -> None:
        if log is not None:
            log(msg)
        elif show:
            bar.write(msg, file=sys.stderr)
        else:
            print(msg, file=sys.stderr, flush=True)

    resumed = sum(j.resume for j in todo)
    if done or stale or resumed:
        say("; ".join(x for x in (f"{len(done)} of {len(jobs)} runs finished earlier: skipped" if done else "",
                                  f"{resumed} unfinished resumed from their checkpoints" if resumed else "",
                                  f"{len(stale)} unfinished run again from step 0" if stale else "") if x))
    k = itertools.count(len(done) + 1)

    def on_done(name, summary, wall):
        res.summaries[name] = summary
        res.ran.append(name)
        say(f"[{next(k)}/{len(jobs)}] " + _status_line(name, summary, wall))
        bar.update(1)

    def on_fail(job, e):
        res.failed[job.name] = f"{type(e).__name__}: {e}".splitlines()[0]
        where = Path(job.out) / ERROR_FILE  # the whole traceback (a worker's included): the line says too little
        where.parent.mkdir(parents=True, exist_ok=True)
        where.write_text("".join(traceback.format_exception(e)))
        say(f"[{next(k)}/{len(jobs)}] FAILED {job.name}: {res.failed[job.name]} (traceback: {where})")
        bar.update(1)

    t0 = time.perf_counter()
    try:
        if backend == "process":
            _run_process(todo, workers, on_done, on_fail)
        else:
            _run_ray(todo, workers, address, out, on_done, on_fail)
    finally:
        bar.close()
    res.wall_s = time.perf_counter() - t0
    # the grid's order, not the finishing order
    res.summaries = {j.name: res.summaries[j.name] for j in jobs if j.name in res.summaries}
    return res


def _record(out: Path, configs, seeds, grid, jobs: list[Job]) -> None:
    """Write ``sweep.json``: what the sweep directory holds. A later sweep into the same
    directory (a subset of its configs or seeds, or more of them) adds to it: ``runs`` keeps
    every run planned there, in the order first planned; ``configs``, ``seeds`` and ``grid``
    are the unions over the calls."""
    path = out / "sweep.json"
    try:
        old = json.loads(path.read_text()) if path.is_file() else {}
    except (OSError, json.JSONDecodeError):
        old = {}
    old = old if isinstance(old, dict) else {}

    def union(a, b):
        a = list(a) if isinstance(a, list) else []
        return a + [x for x in b if x not in a]

    seed_list = list(range(seeds)) if isinstance(seeds, int) else list(seeds)
    old_seeds = old.get("seeds")
    old_seeds = list(range(old_seeds)) if isinstance(old_seeds, int) else old_seeds
    old_seeds = [x for x in old_seeds if isinstance(x, int)] if isinstance(old_seeds, list) else []
    new = {
        "configs": union(old.get("configs"), [str(c) if isinstance(c, (str, Path)) else [str(c[0]), list(c[1])] for c in configs]),
        "seeds": sorted(union(old_seeds, seed_list)),
        "grid": union(old.get("grid"), list(grid or [])),
        "runs": union(old.get("runs"), [j.name for j in jobs]),
    }
    path.write_text(json.dumps(new, indent=2) + "\n")
