"""Faults lose nothing: ``deepmaxq train --resume RUN_DIR`` after SIGINT, SIGKILL or a crash
finishes with the same ``summary.json`` (``primitive_steps``, ``eval``), the same
``metrics.jsonl`` rows (wall times apart) and the same learned tables as a run never stopped.

Faults are injected at a fixed point with ``DEEPMAXQ_FAULT=KIND@UNITS`` (``run.FAULT_ENV``):
``sigint``/``sigkill`` send the real signal to the training process itself, ``crash`` raises
(an in-process stand-in for SIGKILL: nothing is saved, rows written after the last checkpoint
stay in metrics.jsonl). Evaluations are more frequent than checkpoints so that a resume
must also drop the metrics rows written after the checkpoint it continues from.
"""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from deepmaxq import cli
from deepmaxq.errors import CheckpointError
from deepmaxq.experiments import checkpoint, run
from deepmaxq.experiments.config import load_config
from state_util import state_diff

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"
NO_TB = "logger.tensorboard=false"
CASES = {
    "taxi": (CONFIGS / "taxi_maxq.yaml", ["budget.steps=6000", "checkpoint.every=2000", "eval.every=1500", NO_TB]),
    # the real-process tests: shorter, each process pays ~2 s of interpreter + torch start-up
    "taxi_cli": (CONFIGS / "taxi_maxq.yaml", ["budget.steps=3000", "checkpoint.every=1000", "eval.every=1500", NO_TB]),
    "trash": (
        CONFIGS / "trash_coop.yaml",
        ["budget.steps=3000", "checkpoint.every=1000", "eval.every=750", "env.kwargs.max_steps=100", NO_TB],
    ),
    "agv": (
        CONFIGS / "agv_coop.yaml",
        ["budget.sim_time=600", "eval.every=150", "eval.horizon=100", "checkpoint.every=200", NO_TB],
    ),
    # shared tables, the same-subtask context, init_tilde and root_average (its averages steer
    # the evaluations after the resume, so they must come back from the checkpoint too)
    "agv_shared": (
        CONFIGS / "agv_slow_coop_shared.yaml",
        ["budget.sim_time=3000", "eval.every=750", "eval.horizon=500", "checkpoint.every=1000",
         "learner.root_average=0.2", NO_TB],
    ),
    # a user's own domain (examples/user_domain), through its entry point
    "user": (
        ROOT / "examples" / "user_domain" / "configs" / "coop.yaml",
        ["budget.steps=3000", "checkpoint.every=1000", "eval.every=750", "eval.episodes=20", NO_TB],
    ),
}


def _cfg(name: str, *extra: str):
    path, overrides = CASES[name]
    return load_config(path, [*overrides, *extra])


def _rows(run_dir: Path) -> list[dict]:
    """metrics.jsonl without the wall-clock keys (``wall_s``, ``charts/steps_per_s``)."""
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return [{k: v for k, v in r.items() if k not in run.WALL_KEYS} for r in rows]


def _final_agent(run_dir: Path) -> dict:
    state, path = checkpoint.load_latest(run_dir)
    return state["agent"]


def assert_same_run(a: Path, b: Path) -> None:
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in (a, b))
    assert sb["primitive_steps"] == sa["primitive_steps"]
    assert sb["eval"] == sa["eval"]
    assert sb["episodes"] == sa["episodes"] and sb["values_stored"] == sa["values_stored"]
    assert _rows(b) == _rows(a)
    _same_state(_final_agent(b), _final_agent(a))  # every table, counter and generator state


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """One uninterrupted run per case, trained on first use."""
    base = tmp_path_factory.mktemp("reference")
    done: dict[str, Path] = {}

    def get(name: str) -> Path:
        if name not in done:
            run.train(_cfg(name), base / name, progress=False)
            done[name] = base / name
        return done[name]

    return get


# --------------------------------------------------------------------------- in process


@pytest.mark.parametrize(
    "name, fault, left",
    [
        ("taxi", "sigint@3500", ["checkpoint-2000.pt", "checkpoint-3500.pt"]),
        ("trash", "sigint@1750", ["checkpoint-1000.pt", "checkpoint-1750.pt"]),
        ("agv", "crash@450", ["checkpoint-200.pt", "checkpoint-400.pt"]),
        ("agv_shared", "crash@2500", ["checkpoint-1000.pt", "checkpoint-2000.pt"]),
        ("user", "crash@2500", ["checkpoint-1000.pt", "checkpoint-2000.pt"]),
    ],
)
def test_resume_equals_the_uninterrupted_run(tmp_path, reference, name, fault, left):
    out = tmp_path / "run"
    expected = run.Interrupted if fault.startswith("sigint") else RuntimeError
    with pytest.raises(expected):
        run.train(_cfg(name), out, progress=False, fault=fault)
    assert [p.name for p in checkpoint.checkpoints(out)] == left
    assert not (out / "summary.json").exists()
    run.resume(out, progress=False)
    assert_same_run(reference(name), out)


@pytest.mark.parametrize("name, fault", [("taxi", "crash@1700"), ("agv", "crash@180")])
def test_fault_before_the_first_checkpoint_resumes_from_step_0(tmp_path, reference, name, fault):
    """Killed before any checkpoint: the run directory stays (config.yaml, and the metrics rows
    written so far), and --resume trains it from step 0 with that config, saying so once."""
    out = tmp_path / "run"
    with pytest.raises(RuntimeError, match="injected crash"):
        run.train(_cfg(name), out, progress=False, fault=fault)
    assert checkpoint.checkpoints(out) == [] and (out / "config.yaml").is_file()
    assert len(_rows(out)) == 1  # the evaluation before the crash: written, to be dropped
    messages: list[str] = []
    run.resume(out, progress=False, report=messages.append)
    assert len(messages) == 1 and "no checkpoint: starting it from step 0 with its saved config" in messages[0]
    assert_same_run(reference(name), out)


class _FakeClock:
    """``run.time`` with a ``perf_counter`` that advances ``tick`` seconds per call: wall-time
    checkpoints fall at steps fixed by the number of clock reads, the same on every machine."""

    def __init__(self, tick: float):
        import time

        self.t, self.tick, self.strftime = 0.0, tick, time.strftime

    def perf_counter(self) -> float:
        self.t += self.tick
        return self.t


def test_wall_time_checkpoint_then_crash_resumes_to_the_uninterrupted_run(tmp_path, reference, monkeypatch):
    """checkpoint.every_s writes checkpoints between the periodic ones (here: 10 clock reads
    apart; the clock is read every 128 steps and around evaluations; the first periodic
    checkpoint is at 2000); a crash after one resumes from it to the same summary, metrics
    rows and tables as the run never stopped."""
    out = tmp_path / "run"
    monkeypatch.setattr(run, "time", _FakeClock(0.1))
    with pytest.raises(RuntimeError, match="injected crash"):
        run.train(_cfg("taxi", "checkpoint.every_s=1"), out, progress=False, fault="crash@1700")
    monkeypatch.undo()
    (ckpt,) = checkpoint.checkpoints(out)
    step = int(ckpt.stem.split("-")[1])
    assert 0 < step < 1500 and step % 128 == 0  # by wall time, before the evaluation at 1500
    assert [r["steps"] for r in _rows(out)] == [1500]  # written after it: dropped on resume
    run.resume(out, progress=False, report=pytest.fail)
    assert_same_run(reference("taxi"), out)


def test_wall_time_checkpoints_off(tmp_path, monkeypatch):
    """checkpoint.every_s=null: only the periodic checkpoints and the final one, however slow."""
    monkeypatch.setattr(run, "time", _FakeClock(10.0))
    out = tmp_path / "run"
    run.train(_cfg("taxi", "budget.steps=2500", "checkpoint.every_s=null", "checkpoint.keep=5"), out, progress=False)
    assert [p.name for p in checkpoint.checkpoints(out)] == ["checkpoint-2000.pt", "checkpoint-2500.pt"]


def test_sigint_saves_at_the_step_it_stopped_and_restores_the_handler(tmp_path):
    import signal

    out = tmp_path / "run"
    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(run.Interrupted) as info:
        run.train(_cfg("taxi", "budget.steps=3000"), out, progress=False, fault="sigint@2500")
    assert info.value.signum == 2 and info.value.path.name == "checkpoint-2500.pt"
    assert checkpoint.read(info.value.path)["resume"]["loop"]["steps"] == 2500
    assert signal.getsignal(signal.SIGINT) is before  # the run's handler is gone again


@pytest.fixture(scope="module")
def crashed(tmp_path_factory):
    """A Taxi run that crashed at step 4500: checkpoints at 2000 and 4000, metrics rows at
    1500, 3000 and 4500 (the last one after the newest checkpoint). Copy it before use."""
    out = tmp_path_factory.mktemp("crashed") / "run"
    with pytest.raises(RuntimeError):
        run.train(_cfg("taxi"), out, progress=False, fault="crash@4500")
    assert [p.name for p in checkpoint.checkpoints(out)] == ["checkpoint-2000.pt", "checkpoint-4000.pt"]
    assert [r["steps"] for r in _rows(out)] == [1500, 3000, 4500]
    return out


def _copy(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


@pytest.mark.parametrize("damage", ["flip", "truncate"])
def test_corrupt_newest_checkpoint_is_reported_and_the_previous_one_used(tmp_path, reference, crashed, damage):
    out = _copy(crashed, tmp_path / "run")
    newest = out / "checkpoint-4000.pt"
    data = bytearray(newest.read_bytes())
    if damage == "flip":
        data[len(data) // 2] ^= 0xFF
    else:
        data = data[: len(data) // 3]
    newest.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="corrupt or truncated"):
        checkpoint.read(newest)
    messages: list[str] = []
    run.resume(out, progress=False, report=messages.append)
    assert len(messages) == 1
    assert "checkpoint-4000.pt" in messages[0] and "corrupt or truncated" in messages[0]
    assert "resuming from checkpoint-2000.pt" in messages[0]
    assert (out / "checkpoint-4000.pt.corrupt").exists()  # kept as evidence, never loaded again
    assert_same_run(reference("taxi"), out)


def test_resume_with_every_checkpoint_corrupt_is_a_clear_error(tmp_path, crashed, capsys):
    out = _copy(crashed, tmp_path / "run")
    (out / "checkpoint-2000.pt").write_bytes(b"garbage")
    (out / "checkpoint-4000.pt").write_bytes(b"0" * 64 + b"\n")
    assert cli.main(["train", "--resume", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "corrupt or truncated" in err[0]


class _FullDisk:
    """A file whose writes fail with ENOSPC once ``room`` bytes are written."""

    def __init__(self, f, room: int):
        self.f, self.room = f, room

    def write(self, data: bytes) -> int:
        if len(data) > self.room:
            self.f.write(data[: self.room])
            self.room = 0
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.room -= len(data)
        return self.f.write(data)

    def __getattr__(self, name):
        return getattr(self.f, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.f.close()


def _full_disk(monkeypatch, room: int = 100) -> None:
    real_open = open
    monkeypatch.setattr(checkpoint, "open", lambda *a, **k: _FullDisk(real_open(*a, **k), room), raising=False)


def test_disk_full_while_writing_leaves_the_previous_checkpoint_intact(tmp_path, monkeypatch):
    checkpoint.save(tmp_path, 1, {"x": [1, 2, 3]})
    before = (tmp_path / "checkpoint-1.pt").read_bytes()
    _full_disk(monkeypatch)
    for step in (2, 1):  # a new name, and overwriting the existing one
        with pytest.raises(CheckpointError, match="No space left on device"):
            checkpoint.save(tmp_path, step, {"x": list(range(10_000))})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint-1.pt"]  # no temp file left
    assert (tmp_path / "checkpoint-1.pt").read_bytes() == before
    assert checkpoint.load_latest(tmp_path)[0] == {"x": [1, 2, 3]}


def test_disk_full_during_training_stops_the_run_and_resume_recovers(tmp_path, reference, monkeypatch):
    out = tmp_path / "run"
    real_save, real_open = checkpoint.save, open
    calls: list[int] = []

    def fake_open(*args, **kwargs):
        f = real_open(*args, **kwargs)
        return _FullDisk(f, 100) if len(calls) == 2 else f  # the second periodic checkpoint finds the disk full

    def save(run_dir, step, state, keep=2):
        calls.append(step)
        return real_save(run_dir, step, state, keep)

    monkeypatch.setattr(checkpoint, "open", fake_open, raising=False)
    monkeypatch.setattr(checkpoint, "save", save)
    with pytest.raises(CheckpointError, match="No space left"):
        run.train(_cfg("taxi"), out, progress=False)
    assert calls == [2000, 4000]
    monkeypatch.undo()
    assert [p.name for p in checkpoint.checkpoints(out)] == ["checkpoint-2000.pt"]
    assert not list(out.glob("*.tmp"))
    run.resume(out, progress=False)
    assert_same_run(reference("taxi"), out)


def test_resume_refuses_bad_input(tmp_path, capsys):
    taxi = str(CONFIGS / "taxi_maxq.yaml")
    cases = [
        (["train", "--resume", str(tmp_path / "nope")], "is not a directory"),
        (["train", "--resume", str(tmp_path), taxi], "give no CONFIG"),
        (["train"], "needs a CONFIG"),
    ]
    for argv, msg in cases:
        assert cli.main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0], err
    done = tmp_path / "done"
    run.train(_cfg("taxi", "budget.steps=500", "eval.every=500"), done, progress=False)
    assert cli.main(["train", "--resume", str(done)]) == 2
    assert "already complete" in capsys.readouterr().err


def test_checkpoint_without_resume_state_is_a_clear_error(tmp_path, crashed):
    out = _copy(crashed, tmp_path / "run")
    state = checkpoint.read(out / "checkpoint-4000.pt")
    del state["resume"]
    checkpoint.save(out, 4000, state)
    with pytest.raises(CheckpointError, match="no resume state"):
        run.resume(out, progress=False)


# --------------------------------------------------------------------------- real signals, real processes


def _cli(*args, fault: str | None = None) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env.pop(run.FAULT_ENV, None)
    if fault:
        env[run.FAULT_ENV] = fault
    cmd = [sys.executable, "-m", "deepmaxq.cli", *map(str, args)]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120, env=env)


@pytest.mark.parametrize("fault, rc, left", [("sigint@1750", 130, "checkpoint-1750.pt"), ("sigkill@1750", -9, "checkpoint-1000.pt")])
def test_cli_signal_then_resume(tmp_path, reference, fault, rc, left):
    path, overrides = CASES["taxi_cli"]
    out = tmp_path / "run"
    p = _cli("train", path, *overrides, "--out", out, fault=fault)
    assert p.returncode == rc, p.stderr
    if rc == 130:
        err = p.stderr.strip().splitlines()
        assert len(err) == 1 and "interrupted" in err[0] and f"--resume {out}" in err[0], p.stderr
    assert checkpoint.checkpoints(out)[-1].name == left
    if rc == -9:
        assert len(_rows(out)) == 1  # the row at 1500 was written after the checkpoint at 1000
    cfg_file = out / "config.yaml"
    saved = cfg_file.read_text()
    cfg_file.write_text(saved.replace("steps: 3000", "steps: 2000"))  # edited since the checkpoint
    p = _cli("train", "--resume", out, "--no-progress")
    assert p.returncode == 2 and "config.yaml differs from the config its checkpoint was trained with (budget.steps)" in p.stderr
    cfg_file.write_text(saved)
    p = _cli("train", "--resume", out, "--no-progress")
    assert p.returncode == 0, p.stderr
    assert "Traceback" not in p.stderr
    assert p.stderr.strip().splitlines()[-1] == f"deepmaxq: resuming {str(out)!r} from {left} ({left[11:-3]} of 3000 steps)"
    summary = json.loads(p.stdout)
    assert summary["primitive_steps"] == 3000
    assert_same_run(reference("taxi_cli"), out)


def test_cli_sigkill_before_the_first_checkpoint_then_resume(tmp_path, reference):
    """A real SIGKILL before any checkpoint: ``--resume`` warns in one line and starts over."""
    path, overrides = CASES["taxi_cli"]
    out = tmp_path / "run"
    p = _cli("train", path, *overrides, "--out", out, fault="sigkill@600")
    assert p.returncode == -9, p.stderr
    assert checkpoint.checkpoints(out) == [] and (out / "config.yaml").is_file()
    p = _cli("train", "--resume", out, "--no-progress")
    assert p.returncode == 0, p.stderr
    err = p.stderr.strip().splitlines()
    assert err == [f"deepmaxq: warning: run {str(out)!r} has no checkpoint: starting it from step 0 with its saved config"]
    assert_same_run(reference("taxi_cli"), out)


# --------------------------------------------------------------------------- neural learner


def _same_state(x, y) -> None:
    diff = state_diff(x, y)
    assert diff is None, diff


def test_neural_taxi_resumes_exactly_mid_episode(tmp_path):
    """Neural MAXQ-Q on Taxi: networks, optimiser, replay buffers, torch and numpy generators,
    the episode in progress and the env go through a weights_only checkpoint; the resumed
    learner continues exactly as the one never stopped. (At the learner + driver level:
    ``train`` with ``mode=neural`` is wired by the neural helper's ``build_neural_maxq``.)"""
    pytest.importorskip("torchrl")
    import gymnasium as gym
    import numpy as np

    from deepmaxq.envs.taxi.domain import get_env_state, set_env_state
    from deepmaxq.envs.taxi.hierarchy import taxi_hierarchy
    from deepmaxq.experiments.drivers import GymDriver, plain
    from deepmaxq.learners.maxq import EpsilonSchedule
    from deepmaxq.learners.neural_maxq import NeuralConfig, NeuralMaxQ
    from deepmaxq.envs.taxi.hierarchy import taxi_features

    def make():
        h = taxi_hierarchy()
        agent = NeuralMaxQ(h, features=taxi_features(h), config=NeuralConfig(hidden=(16,), batch_size=16),
                           alpha=1.0, gamma=1.0, epsilon=EpsilonSchedule(1.0, 0.05, 100),
                           rng=np.random.default_rng(0), seed=0)
        return agent, GymDriver(gym.make("Taxi-v4"), agent, env_state=(get_env_state, set_env_state))

    a, da = make()
    da.reset(seed=0)
    for _ in range(300):
        da.step()
    assert a.stack  # the checkpoint falls inside an episode
    checkpoint.save(tmp_path, 300, {"agent": a.state_dict(), "episode": plain(a.episode_state()), "driver": da.state_dict()})
    for _ in range(200):
        da.step()
    state = checkpoint.read(tmp_path / "checkpoint-300.pt")
    b, db = make()
    b.load_state_dict(state["agent"])
    b.set_episode_state(state["episode"])
    db.load_state_dict(state["driver"])
    for _ in range(200):
        db.step()
    assert b.grad_steps == a.grad_steps > 0
    _same_state(a.state_dict(), b.state_dict())


# --------------------------------------------------------------------------- divergence guard


def test_non_finite_loss_stops_the_run_at_the_last_good_checkpoint(tmp_path, monkeypatch, capsys):
    """Any learner with ``metrics()`` reporting ``losses/*`` (the neural one) is checked at
    every evaluation and before every checkpoint; here a learner's loss turns NaN after 2500
    steps, so the run stops at the evaluation at 3000 with checkpoint-2000 as the last."""
    import math

    real = run.build_agent
    count = {"n": 0}

    def build(cfg, rng):
        agent = real(cfg, rng)
        act = agent.act

        def counting_act(*a, **k):
            count["n"] += agent.training
            return act(*a, **k)

        agent.act = counting_act
        agent.metrics = lambda: {"losses/Root": math.nan if count["n"] > 2500 else 0.5}
        return agent

    monkeypatch.setattr(run, "build_agent", build)
    path, overrides = CASES["taxi"]
    out = tmp_path / "run"
    code = cli.main(["train", str(path), *overrides, "eval.every=1000", "--out", str(out), "--no-progress"])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "non-finite loss (losses/Root) at steps 3000" in err[0], err
    assert "checkpoint-2000.pt" in err[0]
    assert [p.name for p in checkpoint.checkpoints(out)] == ["checkpoint-2000.pt"]
    assert [r["steps"] for r in _rows(out)] == [1000, 2000]


def test_a_run_of_an_older_deepmaxq_with_a_partial_neural_section_resumes(tmp_path):
    """config.yaml and the checkpoint's config hold every neural setting now; a run written
    before (only the keys its config file gave, in both) is read through today's schema on
    both sides, so resuming it finds no difference."""
    out = tmp_path / "run"
    cfg = load_config(ROOT / "examples" / "user_domain" / "configs" / "coop_neural.yaml",
                      ["budget.steps=1200", "checkpoint.every=600", "eval.every=600", "eval.episodes=3", NO_TB])
    with pytest.raises(run.Interrupted):
        run.train(cfg, out, progress=False, fault="sigint@700")
    given = yaml.safe_load((ROOT / "examples" / "user_domain" / "configs" / "coop_neural.yaml").read_text())["neural"]
    raw = yaml.safe_load((out / "config.yaml").read_text())
    assert set(raw["neural"]) > set(given)  # written in full
    raw["neural"] = given
    (out / "config.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))
    path = checkpoint.checkpoints(out)[-1]
    state = checkpoint.read(path)
    state["resume"]["config"]["neural"] = dict(given)
    checkpoint.save(out, int(path.stem.split("-")[1]), state)
    assert run.resume(out, progress=False)["primitive_steps"] == 1200
