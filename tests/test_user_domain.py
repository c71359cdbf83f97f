"""A user's own environment is a first-class domain: ``examples/user_domain`` (an installed
package with an entry point, a two-agent PettingZoo env of its own with ndarray observations)
gets every tool by ``env.id`` -- train, eval, trace, sweep, compare, neural mode -- and so
does a domain registered in process or named by ``module:factory``. (Resume: tests/test_resume.py.)"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

import deepmaxq
from deepmaxq import cli
from deepmaxq.errors import ConfigError

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "examples" / "user_domain" / "configs"
FAST = ["budget.steps=4000", "eval.every=2000", "eval.episodes=20", "checkpoint.every=null", "logger.tensorboard=false"]


def main(*args) -> int:
    return cli.main([str(a) for a in args])


@pytest.fixture(scope="module")
def coop_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("user") / "coop"
    assert main("train", CONFIGS / "coop.yaml", *FAST, "--out", out, "--no-progress") == 0
    return out


def test_train_eval_trace_by_entry_point(coop_run, capsys):
    summary = json.loads((coop_run / "summary.json").read_text())
    assert summary["env"] == "firefighters" and summary["primitive_steps"] == 4000
    ev = summary["eval"]
    assert ev["eval_episodes"] == 20 and ev["finished"] == 1.0 and ev["mean_steps"] < 12
    capsys.readouterr()
    assert main("eval", coop_run) == 0
    assert json.loads(capsys.readouterr().out) == ev  # fixed evaluation seeds: the same numbers again
    assert main("trace", coop_run, "--seed", "3") == 0
    text = capsys.readouterr().out
    assert "Learned policy for agent 1" in text and "GoTo(" in text and "end: return" in text
    from firefighters.env import FirefightersEnv

    first = FirefightersEnv(9, 100).reset(seed=3)[0]  # the start state, as each agent sees it
    assert text.splitlines()[0] == "start: " + "; ".join(f"agent {k} sees {tuple(int(x) for x in o)}"
                                                          for k, o in enumerate(first.values()))


def test_loaded_agent_is_a_plain_policy_on_the_pettingzoo_env(coop_run):
    from firefighters import FirefightersEnv

    agent = deepmaxq.load(coop_run)
    env = FirefightersEnv()
    lengths = []
    for seed in range(20):
        obs, _ = env.reset(seed=10_000 + seed)
        agent.reset()
        for t in range(1, 101):
            obs, rew, term, trunc, _ = env.step(agent.act(obs))  # a dict of ndarrays in, a dict of actions out
            if all(term.values()) or all(trunc.values()):
                break
        assert all(term.values())
        lengths.append(t)
    assert np.mean(lengths) < 12


def test_sweep_and_compare(tmp_path, capsys):
    out = tmp_path / "sweep"
    assert main("sweep", CONFIGS / "coop.yaml", CONFIGS / "selfish.yaml", *FAST, "--seeds", "2", "--out", out,
                "--no-progress") == 0
    assert main("compare", out, "--no-plots") == 0
    table = (out / "compare.md").read_text()
    assert "coop" in table and "selfish" in table and "mean_return" in table


def test_neural_mode_with_derived_features(tmp_path):
    cfg = deepmaxq.load_config(CONFIGS / "coop_neural.yaml", ["budget.steps=600", "eval.every=600", "eval.episodes=5",
                                                               "logger.tensorboard=false"])
    summary = deepmaxq.train(cfg, tmp_path / "run", progress=False)
    assert summary["mode"] == "neural" and summary["eval"]["eval_episodes"] == 5 and summary["device"] == "cpu"
    team = deepmaxq.load(tmp_path / "run")
    assert team.agents[0].joint_levels == 1
    # config.yaml holds every neural setting the run used, not only those the config file gave
    saved = yaml.safe_load((tmp_path / "run" / "config.yaml").read_text())["neural"]
    assert saved["lr"] == cfg.neural["lr"] and saved["hidden"] == list(cfg.neural["hidden"]) and "huber_delta" in saved


@pytest.mark.skipif(__import__("torch").cuda.is_available(), reason="the fallback is for a machine without CUDA")
def test_a_run_trained_on_cuda_loads_on_a_machine_without_it(tmp_path, capsys):
    cfg = deepmaxq.load_config(CONFIGS / "coop_neural.yaml", ["budget.steps=300", "eval.every=300", "eval.episodes=3",
                                                               "logger.tensorboard=false"])
    summary = deepmaxq.train(cfg, tmp_path / "run", progress=False)
    path = tmp_path / "run" / "config.yaml"
    path.write_text(path.read_text().replace("device: cpu", "device: cuda"))  # as a GPU machine writes it
    capsys.readouterr()
    assert deepmaxq.evaluate(tmp_path / "run") == summary["eval"]
    assert "was trained on cuda; this machine has no CUDA device: loading it on the CPU" in capsys.readouterr().err


def test_module_factory_id_and_register_domain(tmp_path):
    from firefighters.domain import domain

    overrides = [*FAST, "budget.steps=500", "eval.every=500", "eval.episodes=3"]
    by_path = deepmaxq.load_config(CONFIGS / "coop.yaml", ["env.id=firefighters.domain:domain", *overrides])
    deepmaxq.register_domain("my_fire", domain())
    by_name = deepmaxq.load_config(CONFIGS / "coop.yaml", ["env.id=my_fire", *overrides])
    a = deepmaxq.train(by_path, tmp_path / "a", progress=False)
    b = deepmaxq.train(by_name, tmp_path / "b", progress=False)
    assert a["eval"] == b["eval"]
    with pytest.raises(ConfigError, match="registered already"):
        deepmaxq.register_domain("my_fire", domain)
    with pytest.raises(ConfigError, match="registered in this process only"):  # spawned workers cannot see it
        deepmaxq.sweep([(CONFIGS / "coop.yaml", ["env.id=my_fire"])], seeds=2, out=tmp_path / "sw", workers=2)


@pytest.mark.parametrize("override, message", [
    ("env.kwargs.length=abc", "config key 'env.kwargs.length'"),
    ("env.kwargs.lenght=9", "config key 'env.kwargs.lenght': unknown for firefighters"),
    ("env.id=firefighters.nowhere:domain", "cannot import 'firefighters.nowhere'"),
    ("env.id=no_such_domain", "unknown environment 'no_such_domain'"),
    ("learner.name=maxq", "unknown config key 'learner.joint_levels' for learner maxq"),
    ("learner.name=maxq ~learner.joint_levels", "maxq is single-agent"),
])
def test_bad_user_config_is_one_line(override, message, capsys):
    assert main("train", CONFIGS / "coop.yaml", *override.split()) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err


def test_the_example_package_is_installed_by_the_projects_own_setup():
    """``make setup`` installs examples/user_domain: its entry point is what ``env.id`` finds."""
    out = subprocess.run([sys.executable, "-c", "from deepmaxq.domain import known_domains; print(known_domains())"],
                         capture_output=True, text=True, check=True).stdout
    assert "firefighters" in out


def test_a_module_factory_id_is_found_in_the_working_directory(tmp_path, monkeypatch):
    """``env.id: "mydom:domain"`` for a mydom.py beside the user's config: found in the working
    directory, as ``python -m`` would; elsewhere the error says where modules are looked for."""
    (tmp_path / "streetdom.py").write_text("from firefighters.domain import domain\n")
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    monkeypatch.chdir(tmp_path)
    cfg = deepmaxq.load_config(CONFIGS / "coop.yaml", ["env.id=streetdom:domain", *FAST, "budget.steps=300",
                                                        "eval.every=300", "eval.episodes=2"])
    assert cfg.env.id == "streetdom:domain"
    with pytest.raises(ConfigError, match="is the directory that holds it on PYTHONPATH"):
        deepmaxq.load_config(CONFIGS / "coop.yaml", ["env.id=nosuchdom:domain"])


def test_a_domain_that_builds_the_wrong_thing_is_named_before_a_run_starts(tmp_path):
    """make_env that gives no env, hierarchy that gives no Hierarchy, a primitive whose action
    the env's action space does not hold: one ConfigError naming the domain and what is wrong,
    and no run directory left."""
    from dataclasses import replace

    from firefighters.domain import domain

    from deepmaxq import Hierarchy, Primitive, Task

    def bad_actions(kw):
        return Hierarchy("Root", [Task("Root", ["Jump"], terminal=lambda s: False), Primitive("Jump", 7)])

    cases = {
        "no_env": (dict(make_env=lambda kw: "street"), "make_env gave a str, not a gymnasium env"),
        "no_hierarchy": (dict(hierarchy=lambda kw: "Root"), "hierarchy gave a str, not a deepmaxq Hierarchy"),
        "bad_action": (dict(hierarchy=bad_actions), "primitive 'Jump' executes action 7, which the env's action space"),
    }
    for name, (change, message) in cases.items():
        deepmaxq.register_domain(f"ff_{name}", replace(domain(), **change), replace=True)
        cfg = deepmaxq.load_config(CONFIGS / "selfish.yaml", [f"env.id=ff_{name}", *FAST])
        with pytest.raises(ConfigError, match=message):
            deepmaxq.train(cfg, tmp_path / name, progress=False)
        assert not (tmp_path / name).exists()
