"""The ``deepmaxq`` command line, run as a user runs it (a subprocess), and ``run.load``.

* ``train`` writes a complete run directory; ``eval`` and ``trace`` read it back;
* every kind of bad input exits with code 2 and exactly one line on stderr, no traceback, and
  leaves no run directory behind (DESIGN.md, Sec. 4).

Every bad input goes through the CLI's ``main`` in process; a subset also runs as a real
subprocess (each one pays ~2 s of interpreter + torch start-up).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"
TAXI = str(CONFIGS / "taxi_maxq.yaml")
TINY = ["budget.steps=2000", "eval.every=1000"]


def cli(*args) -> list[str]:
    return [sys.executable, "-m", "deepmaxq.cli", *map(str, args)]


def run(*args, cwd=None, timeout=120) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.run(cli(*args), cwd=cwd or ROOT, capture_output=True, text=True, timeout=timeout, env=env)


@pytest.fixture(scope="module")
def taxi_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("cli") / "taxi_run"
    p = run("train", TAXI, *TINY, "--out", out, "--seed", 3)
    assert p.returncode == 0, p.stderr
    assert "Traceback" not in p.stderr
    summary = json.loads(p.stdout)  # the summary is printed as JSON
    assert summary["primitive_steps"] == 2000
    return out


# --------------------------------------------------------------------------- train / eval / trace


def test_train_writes_a_complete_run_directory(taxi_run):
    names = {p.name for p in taxi_run.iterdir()}
    assert {"config.yaml", "metrics.jsonl", "tb", "summary.json"} <= names
    ckpts = sorted(taxi_run.glob("checkpoint-*.pt"))
    assert [p.name for p in ckpts] == ["checkpoint-2000.pt"]
    assert not list(taxi_run.glob("*.tmp"))
    assert any(p.name.startswith("events.out.tfevents") for p in (taxi_run / "tb").iterdir())

    summary = json.loads((taxi_run / "summary.json").read_text())
    for key in ("env", "learner", "mode", "seed", "primitive_steps", "wall_s", "eval"):
        assert key in summary, key
    assert (summary["env"], summary["learner"], summary["mode"], summary["seed"]) == ("taxi", "maxq", "tabular", 3)
    assert summary["primitive_steps"] == 2000 and summary["wall_s"] > 0
    assert isinstance(summary["eval"]["mean_return"], float)

    rows = [json.loads(line) for line in (taxi_run / "metrics.jsonl").read_text().splitlines()]
    assert [r["steps"] for r in rows] == [1000, 2000]
    assert rows[-1]["mean_return"] == summary["eval"]["mean_return"]

    # config.yaml is the resolved config: overrides applied, and it loads back
    from deepmaxq.experiments.config import load_config

    cfg = load_config(taxi_run / "config.yaml")
    assert cfg.seed == 3 and cfg.budget.steps == 2000 and cfg.eval.every == 1000


def test_eval_reproduces_the_final_evaluation(taxi_run):
    p = run("eval", taxi_run)
    assert p.returncode == 0, p.stderr
    result = json.loads(p.stdout)
    summary = json.loads((taxi_run / "summary.json").read_text())
    assert result["mean_return"] == pytest.approx(summary["eval"]["mean_return"])
    assert result["start_states"] == 300


def test_trace_prints_the_hierarchical_policy(taxi_run):
    p = run("trace", taxi_run)
    assert p.returncode == 0, p.stderr
    lines = p.stdout.splitlines()
    assert lines[0].startswith("start: taxi at")
    assert lines[1] == "Root"
    assert any(line.startswith("  Get") or line.startswith("  Put") for line in lines)
    assert lines[-1].startswith("end: return")


def test_load_returns_a_greedy_agent_with_values(taxi_run):
    from deepmaxq.experiments.run import load

    agent = load(taxi_run)
    assert agent.training is False
    import gymnasium as gym

    env = gym.make("Taxi-v4")
    obs, _ = env.reset(seed=0)
    agent.reset()
    a = agent.act(int(obs))
    assert a in range(6)
    s = int(obs)
    v = agent.value("Root", s)
    assert isinstance(v, float) and np.isfinite(v)
    # V(Root, s) = V(child, s) + C(Root, s, child) for the greedy child (Get here: no passenger aboard)
    c = agent.completion("Root", s, "Get")
    assert v == pytest.approx(agent.value("Get", s) + c)
    env.close()


def test_top_level_load_is_run_load(taxi_run):
    """DESIGN.md Sec. 4: ``deepmaxq.load(run_dir)`` returns the agent."""
    import deepmaxq
    from deepmaxq.experiments.run import load

    a, b = deepmaxq.load(taxi_run), load(taxi_run)
    assert a.training is False
    s = 42
    assert a.value("Root", s) == b.value("Root", s)
    a.reset()
    b.reset()
    assert a.act(s) == b.act(s)


# --------------------------------------------------------------------------- bad input


def _bad_cases(base: Path, good_run: Path) -> dict:
    """name -> (argv, the run directory that must not appear or must stay as it was)."""
    base.mkdir(parents=True, exist_ok=True)
    bad_yaml = base / "bad.yaml"
    bad_yaml.write_text("env: [taxi\nlearner: {name: maxq\n")
    not_a_run = base / "not_a_run"
    not_a_run.mkdir()
    (not_a_run / "notes.txt").write_text("hello")
    corrupt = base / "corrupt_run"
    shutil.copytree(good_run, corrupt)
    ck = next(corrupt.glob("checkpoint-*.pt"))
    data = bytearray(ck.read_bytes())
    for i in range(len(data) // 2, len(data) // 2 + 8):
        data[i] ^= 0xFF
    ck.write_bytes(bytes(data))
    truncated = base / "truncated_run"
    shutil.copytree(good_run, truncated)
    ck = next(truncated.glob("checkpoint-*.pt"))
    ck.write_bytes(ck.read_bytes()[: ck.stat().st_size // 3])
    nonempty = base / "nonempty"
    nonempty.mkdir()
    (nonempty / "keep.txt").write_text("mine")
    a_file = base / "a_file"
    a_file.write_text("not a directory")
    a_sweep = base / "a_sweep"
    a_sweep.mkdir()
    (a_sweep / "sweep.json").write_text('{"runs": []}')
    unfinished = base / "unfinished_run"  # stopped before its first checkpoint
    unfinished.mkdir()
    shutil.copy(good_run / "config.yaml", unfinished / "config.yaml")

    def train(name, *args, config=TAXI):
        out = base / f"out_{name}"
        return ["train", config, *TINY, *args, "--out", out], out

    trash_coop = str(CONFIGS / "trash_coop.yaml")
    return {
        "unknown key": train("unknown", "learner.foo=1"),
        "bare override after an option": (["train", TAXI, "--out", base / "out_bare", *TINY, "learner.alpha"], base / "out_bare"),
        "seed given twice": train("seed_twice", "--seed", "3", "seed=4"),
        "unknown section": train("unknown_section", "bogus.x=1"),
        "wrong type": train("type", "learner.alpha=abc"),
        "negative alpha": train("alpha", "learner.alpha=-0.5"),
        "gamma above 1": train("gamma", "learner.gamma=1.5"),
        "unknown env id": train("env", "env.id=nope"),
        "unknown learner": train("learner", "learner.name=sarsa"),
        "learner not for env": train("learner_env", "learner.name=coop"),
        "missing config file": train("missing", config=str(base / "nope.yaml")),
        "unparsable yaml": train("yaml", config=str(bad_yaml)),
        "coop on one robot": train("coop1", "env.kwargs.n_robots=1", config=trash_coop),
        "unknown neural key in tabular mode": train("neural_key", "neural.hiden=[8]"),
        "NaN neural value": train("neural_nan", "mode=neural", "neural.lr=.nan"),
        "fractional neural count": train("neural_frac", "mode=neural", "neural.batch_size=2.5"),
        "neural widths not a list": train("neural_hidden", "mode=neural", "neural.hidden=64"),
        "neural section in tabular mode": train("neural_tabular", "neural.hidden=[8]"),
        "out is not empty": (["train", TAXI, *TINY, "--out", nonempty], None),
        "out is an unfinished run": (["train", TAXI, *TINY, "--out", unfinished], None),
        "out is a finished run": (["train", TAXI, *TINY, "--out", good_run], None),
        "out is a file": (["train", TAXI, *TINY, "--out", a_file], None),
        "out cannot be created": (["train", TAXI, *TINY, "--out", a_file / "run"], a_file / "run"),
        "eval of a non-run dir": (["eval", not_a_run], None),
        "eval of a missing dir": (["eval", base / "missing_run"], None),
        "eval of a corrupted checkpoint": (["eval", corrupt], None),
        "eval of a truncated checkpoint": (["eval", truncated], None),
        "trace of a corrupted checkpoint": (["trace", corrupt], None),
        "trace with a negative seed": (["trace", good_run, "--seed", "-3"], None),
        "config is a directory": train("config_dir", config=str(not_a_run)),
        "config is a run directory": train("config_run", config=str(unfinished)),
        "config is a finished run": train("config_done", config=str(good_run)),
        "budget.steps not a number": train("steps_bad", "budget.steps=1e3.5"),
        "budget.steps fractional": train("steps_frac", "budget.steps=10.5"),
        "compare of a run": (["compare", good_run], None),
        "resume of a sweep": (["train", "--resume", a_sweep], None),
        "sweep: a grid value twice": (["sweep", TAXI, "learner.alpha=0.5,0.5", "--out", base / "sw1"], base / "sw1"),
        "sweep: a negative first seed": (["sweep", TAXI, "--seed-start", "-5", "--out", base / "sw2"], base / "sw2"),
        "sweep: out is a file": (["sweep", TAXI, "--out", a_file], None),
        "sweep: --address without ray": (["sweep", TAXI, "--address", "1.2.3.4:6379", "--out", base / "sw3"], base / "sw3"),
        "sweep: a grid over the learner": (["sweep", trash_coop, "learner.name=coop,selfish", "--out", base / "sw4"], base / "sw4"),
    }


@pytest.fixture(scope="module")
def bad_cases(taxi_run, tmp_path_factory):
    base = tmp_path_factory.mktemp("bad")
    cwd = base / "cwd"  # the default runs/ directory would appear here
    cwd.mkdir()
    return _bad_cases(base / "in", taxi_run), cwd, base / "in"


# Run as subprocesses too (each pays ~2 s of interpreter + torch start-up, so a subset: one per
# layer that can fail -- schema, domain check, the filesystem, checkpoints).
SUBPROCESS = ["wrong type", "coop on one robot", "out is not empty", "eval of a truncated checkpoint",
              "trace with a negative seed", "config is a run directory"]


@pytest.fixture(scope="module")
def bad_subprocess_results(bad_cases):
    cases, cwd, _ = bad_cases
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    results = {}
    for i in range(0, len(SUBPROCESS), 2):  # two at a time: one per core
        procs = {
            name: subprocess.Popen(cli(*cases[name][0]), cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
            for name in SUBPROCESS[i : i + 2]
        }
        for name, p in procs.items():
            stdout, stderr = p.communicate(timeout=300)
            results[name] = (p.returncode, stdout, stderr)
    return results


BAD = [
    "unknown key", "bare override after an option", "seed given twice", "unknown section", "wrong type", "negative alpha", "gamma above 1", "unknown env id",
    "unknown learner", "learner not for env", "missing config file", "unparsable yaml", "coop on one robot",
    "out is not empty", "out is a file", "out cannot be created", "eval of a non-run dir", "eval of a missing dir", "eval of a corrupted checkpoint",
    "eval of a truncated checkpoint", "trace of a corrupted checkpoint", "trace with a negative seed",
    "config is a directory", "config is a run directory", "config is a finished run", "budget.steps not a number", "budget.steps fractional",
    "compare of a run", "resume of a sweep", "sweep: a grid value twice", "sweep: a negative first seed", "sweep: out is a file", "sweep: --address without ray",
    "sweep: a grid over the learner", "unknown neural key in tabular mode", "NaN neural value", "fractional neural count",
    "neural widths not a list", "neural section in tabular mode", "out is an unfinished run", "out is a finished run",
]
EXPECT = {  # a word the one line must contain
    "unknown key": "learner.foo",
    "bare override after an option": "override 'learner.alpha' is not key=value",
    "seed given twice": "give the seed once",
    "unknown section": "bogus",
    "wrong type": "learner.alpha",
    "negative alpha": "learner.alpha",
    "gamma above 1": "learner.gamma",
    "unknown env id": "nope",
    "unknown learner": "learner.name",
    "learner not for env": "learner.name",
    "missing config file": "does not exist",
    "unparsable yaml": "YAML",
    "coop on one robot": "2 agents",
    "out is not empty": "not empty",
    "out is a file": "a_file",
    "out cannot be created": "a_file",
    "eval of a non-run dir": "not a deepmaxq run",
    "eval of a missing dir": "not a directory",
    "eval of a corrupted checkpoint": "corrupt",
    "eval of a truncated checkpoint": "truncated",
    "trace of a corrupted checkpoint": "corrupt",
    "trace with a negative seed": "--seed must be >= 0",
    "config is a directory": "is a directory",
    "config is a run directory": "deepmaxq train --resume",
    "config is a finished run": "its config: ",
    "budget.steps not a number": "budget.steps",
    "budget.steps fractional": "fractional part",
    "compare of a run": "is a run, not a sweep: deepmaxq eval",
    "resume of a sweep": "is a sweep directory, not a run",
    "sweep: a grid value twice": "a value given twice",
    "sweep: a negative first seed": "--seed-start",
    "sweep: out is a file": "is a file",
    "sweep: --address without ray": "--backend ray",
    "sweep: a grid over the learner": "compare learners as configs of their own",
    "unknown neural key in tabular mode": "unknown config key 'neural.hiden'",
    "NaN neural value": "config key 'neural.lr': must be finite",
    "fractional neural count": "config key 'neural.batch_size'",
    "neural widths not a list": "a list of layer widths",
    "neural section in tabular mode": "the neural section is for mode: neural",
    "out is an unfinished run": "holds an unfinished run: continue it with deepmaxq train --resume",
    "out is a finished run": "holds a finished run: give another --out",
}


def _check_bad(name, rc, stdout, stderr, out, cwd):
    assert rc == 2, (rc, stderr)
    assert "Traceback" not in stderr and "Traceback" not in stdout
    lines = stderr.splitlines()
    assert len(lines) == 1, stderr
    assert lines[0].startswith("deepmaxq: error: ")
    assert EXPECT[name] in lines[0], lines[0]
    assert stdout == ""
    if out is not None:
        assert not out.exists(), f"{out} left behind"
    assert not (cwd / "runs").exists()


@pytest.mark.parametrize("name", BAD)
def test_bad_input_exits_2_with_one_line(bad_cases, name, capsys, monkeypatch):
    """In process, through the CLI's ``main`` (what the console script calls)."""
    from deepmaxq.cli import main

    cases, cwd, _ = bad_cases
    argv, out = cases[name]
    monkeypatch.chdir(cwd)
    rc = main([str(a) for a in argv])
    captured = capsys.readouterr()
    _check_bad(name, rc, captured.out, captured.err, out, cwd)


@pytest.mark.parametrize("name", SUBPROCESS)
def test_bad_input_as_a_subprocess(bad_cases, bad_subprocess_results, name):
    cases, cwd, _ = bad_cases
    rc, stdout, stderr = bad_subprocess_results[name]
    _check_bad(name, rc, stdout, stderr, cases[name][1], cwd)


def test_bad_input_leaves_inputs_untouched(bad_cases, bad_subprocess_results):
    _, _, base = bad_cases
    assert [p.name for p in (base / "nonempty").iterdir()] == ["keep.txt"]
    assert (base / "nonempty" / "keep.txt").read_text() == "mine"
    assert sorted(p.name for p in (base / "not_a_run").iterdir()) == ["notes.txt"]
    assert (base / "a_file").read_text() == "not a directory"


def test_bad_input_leaves_a_run_given_as_config_untouched(bad_cases, bad_subprocess_results, taxi_run):
    """``deepmaxq train RUN_DIR`` (a run directory as CONFIG) refuses without writing into it."""
    cases, _, base = bad_cases
    assert cases["config is a finished run"][0][1] == str(taxi_run)
    assert {"config.yaml", "summary.json", "checkpoint-2000.pt"} <= {p.name for p in taxi_run.iterdir()}
    assert not list(taxi_run.glob("*.tmp"))
    assert [p.name for p in (base / "unfinished_run").iterdir()] == ["config.yaml"]


@pytest.mark.parametrize("value, steps", [("1e3", 1000), ("1.5e3", 1500), ("1E4", 10000), ("1.5e+3", 1500), ("2000.0", 2000)])
def test_integral_scientific_notation_is_an_integer_count(value, steps):
    """``budget.steps=1e3`` (a string to YAML 1.1) means 1000; the field stays an int."""
    from deepmaxq.experiments.config import load_config

    cfg = load_config(TAXI, [f"budget.steps={value}", "eval.episodes=1e2"])
    assert cfg.budget.steps == steps and type(cfg.budget.steps) is int
    assert cfg.eval.episodes == 100 and type(cfg.eval.episodes) is int


@pytest.mark.parametrize("value", ["1e3.5", "10.5", "1e-3", "2.5e0", "abc", "1e3x"])
def test_non_integral_counts_are_refused(value):
    from deepmaxq.errors import ConfigError
    from deepmaxq.experiments.config import load_config

    with pytest.raises(ConfigError, match="config key 'budget.steps': Input should be a valid integer"):
        load_config(TAXI, [f"budget.steps={value}"])


def test_a_config_file_that_is_not_utf8_is_a_config_error(tmp_path):
    from deepmaxq.errors import ConfigError
    from deepmaxq.experiments.config import load_config

    (tmp_path / "c.yaml").write_bytes(b"seed: 0\n# \xff\xfe\n")
    with pytest.raises(ConfigError, match=r"c.yaml' is not UTF-8 text$"):
        load_config(tmp_path / "c.yaml")


def test_version_prints_the_package_version():
    import deepmaxq

    p = run("--version")
    assert p.returncode == 0, p.stderr
    assert p.stdout == f"deepmaxq {deepmaxq.__version__}\n" and p.stderr == ""


def test_python_m_deepmaxq_and_a_reader_that_leaves_early(taxi_run):
    """``python -m deepmaxq`` is the command; output into a pipe whose reader has gone (``| head``)
    ends quietly, exit code 0, no BrokenPipeError traceback."""
    r, w = os.pipe()
    os.close(r)  # the reader is gone before anything is written
    try:
        p = subprocess.run([sys.executable, "-m", "deepmaxq", "trace", str(taxi_run)], stdout=w, stderr=subprocess.PIPE,
                           text=True, timeout=120, cwd=ROOT)
    finally:
        os.close(w)
    assert p.returncode == 0 and "Traceback" not in p.stderr, p.stderr
