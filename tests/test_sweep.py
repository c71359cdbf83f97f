"""Sweeps and comparisons (``deepmaxq.experiments.sweep`` / ``compare``), on tiny Taxi runs.

* a 2-config x 2-seed sweep on a 2-worker process pool gives the same summaries, bit for
  bit, as the same runs one after another in this process (seeding comes from the config);
* a sweep interrupted half-way (a run directory without summary.json) finishes every run
  exactly once when started again;
* ``compare`` writes compare.md / compare.csv with the right numbers, and plots;
* the Ray backend (local instance, 2 CPUs) gives the process pool's summaries (skipped when
  Ray is not installed: ``pip install 'deepmaxq[ray]'``);
* a sweep killed with SIGTERM takes its worker processes with it.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from deepmaxq.cli import main as cli_main
from deepmaxq.errors import ConfigError, RunDirError
from deepmaxq.experiments import run as run_module
from deepmaxq.experiments import sweep as sw
from deepmaxq.experiments.compare import bootstrap_ci, compare
from deepmaxq.experiments.config import load_config
from deepmaxq.experiments.run import train

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = [ROOT / "configs" / "taxi_maxq.yaml", ROOT / "configs" / "taxi_flat_q.yaml"]
TINY = ["budget.steps=1000", "eval.every=500", "logger.tensorboard=false"]
NAMES = ["taxi_maxq__seed0", "taxi_maxq__seed1", "taxi_flat_q__seed0", "taxi_flat_q__seed1"]
WALL = ("wall_s", "train_steps_per_s")  # the only fields allowed to differ between runs


def _strip(s: dict) -> dict:
    return {k: v for k, v in s.items() if k not in WALL}


@pytest.fixture(scope="module")
def pool_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "pool"
    res = sw.sweep(CONFIGS, 2, TINY, out=out, workers=2, progress=False, log=lambda m: None)
    assert not res.failed
    return res


def test_pool_equals_sequential_bit_for_bit(pool_sweep, tmp_path):
    assert list(pool_sweep.summaries) == NAMES
    assert sorted(pool_sweep.ran) == sorted(NAMES) and not pool_sweep.skipped
    for name in NAMES:
        config, seed = name.rsplit("__seed", 1)
        cfg = load_config(ROOT / "configs" / f"{config}.yaml", TINY + [f"seed={seed}"])
        seq = train(cfg, tmp_path / name, progress=False)
        assert _strip(seq) == _strip(pool_sweep.summaries[name])  # == on floats: bit for bit
        on_disk = json.loads((pool_sweep.out / name / "summary.json").read_text())
        assert _strip(on_disk) == _strip(seq)
        assert (pool_sweep.out / name / "config.yaml").read_text() == (tmp_path / name / "config.yaml").read_text()
    # the two configs and the two seeds really are different runs
    s = pool_sweep.summaries
    assert s["taxi_maxq__seed0"]["eval"] != s["taxi_maxq__seed1"]["eval"]
    assert s["taxi_maxq__seed0"]["learner"] == "maxq" and s["taxi_flat_q__seed0"]["learner"] == "flat_q"


def test_interrupted_sweep_finishes_every_run_once(pool_sweep, tmp_path):
    out = tmp_path / "resumed"
    shutil.copytree(pool_sweep.out, out)
    victim = out / "taxi_flat_q__seed0"  # killed after its last checkpoint, half-way through a line
    (victim / "summary.json").unlink()
    with open(victim / "metrics.jsonl", "a") as f:
        f.write('{"steps": 1500.0, "trunc')
    lost = out / "taxi_maxq__seed1"  # killed, and its learning curve lost rows: run again from nothing
    (lost / "summary.json").unlink()
    (lost / "metrics.jsonl").write_text('{"steps": 500.0, "trunc')
    kept = {n: (out / n / "summary.json").stat().st_mtime_ns for n in NAMES if n not in (victim.name, lost.name)}
    said = []
    res = sw.sweep(CONFIGS, 2, TINY, out=out, workers=2, progress=False, log=said.append)
    assert sorted(res.ran) == sorted([victim.name, lost.name])
    assert sorted(res.skipped) == sorted(kept) and "2 unfinished resumed from their checkpoints" in said[0]
    assert {n: (out / n / "summary.json").stat().st_mtime_ns for n in kept} == kept  # not rerun
    assert {n: _strip(s) for n, s in res.summaries.items()} == {n: _strip(s) for n, s in pool_sweep.summaries.items()}
    for d in (victim, lost):
        rows = (d / "metrics.jsonl").read_text().splitlines()
        assert [json.loads(r)["steps"] for r in rows] == [500.0, 1000.0]  # no row lost, none twice
    again = sw.sweep(CONFIGS, 2, TINY, out=out, workers=2, progress=False, log=lambda m: None)
    assert again.ran == [] and len(again.skipped) == 4


def test_a_sweep_removes_nothing_it_would_not_make_and_keeps_a_group_one_config(pool_sweep, tmp_path):
    """An unfinished directory of another config (or not a run), a finished run of one of the
    sweep's groups with another config, a grid value given twice, an --out that is a file or a
    run: each refused before anything runs, nothing removed."""
    out = tmp_path / "s"
    shutil.copytree(pool_sweep.out, out)
    other = out / "taxi_maxq__seed0"
    (other / "summary.json").unlink()
    (other / "config.yaml").write_text((other / "config.yaml").read_text().replace("seed: 0", "seed: 7"))
    with pytest.raises(RunDirError, match="unfinished run of another config"):
        sw.sweep(CONFIGS, 2, TINY, out=out, progress=False, log=lambda m: None)
    assert (other / "config.yaml").is_file()  # not removed
    shutil.rmtree(out)
    shutil.copytree(pool_sweep.out, out)
    with pytest.raises(RunDirError, match="is of group 'taxi_maxq' but differs .* in budget.steps"):
        sw.sweep([CONFIGS[0]], [2], [x for x in TINY if not x.startswith("budget.steps")] + ["budget.steps=700"],
                 out=out, progress=False, log=lambda m: None)
    with pytest.raises(ConfigError, match="a value given twice"):
        sw.plan(CONFIGS, 1, ["learner.alpha=0.5,0.5"], out=tmp_path / "t")
    (tmp_path / "f").write_text("x")
    with pytest.raises(ConfigError, match="is a file"):
        sw.plan(CONFIGS, 1, [], out=tmp_path / "f")
    with pytest.raises(ConfigError, match="is a run directory"):
        sw.plan(CONFIGS, 1, [], out=out / "taxi_maxq__seed1")


def test_compare_refuses_a_group_of_two_configs_and_a_failed_run_keeps_its_traceback(pool_sweep, tmp_path, monkeypatch):
    out = tmp_path / "c"
    shutil.copytree(pool_sweep.out, out)
    cfg = out / "taxi_maxq__seed1" / "config.yaml"
    raw = yaml.safe_load(cfg.read_text())
    raw["learner"]["alpha"] = 0.3 if raw["learner"]["alpha"] != 0.3 else 0.4
    cfg.write_text(yaml.safe_dump(raw, sort_keys=False))
    (out / "sweep.json").write_text("{bad")  # a damaged record loses only the order
    with pytest.raises(RunDirError, match="differ in learner.alpha"):
        compare(out, plots=False)
    (out / "taxi_maxq__seed1").rename(tmp_path / "aside")
    assert {r.group for r in compare(out, plots=False)["rows"]} <= {"taxi_maxq", "taxi_flat_q"}  # the order lost, not the runs

    def broken(*args, **kw):
        raise RuntimeError("the env fell over")

    monkeypatch.setattr(run_module, "train", broken)
    res = sw.sweep([CONFIGS[0]], 1, TINY, out=tmp_path / "f", progress=False, log=lambda m: None)
    err = (tmp_path / "f" / "taxi_maxq__seed0" / "error.txt").read_text()
    assert res.failed == {"taxi_maxq__seed0": "RuntimeError: the env fell over"}
    assert "Traceback" in err and "in broken" in err and "the env fell over" in err
    monkeypatch.undo()  # the env mended: the same sweep runs the failed run again
    again = sw.sweep([CONFIGS[0]], 1, TINY, out=tmp_path / "f", progress=False, log=lambda m: None)
    assert again.ran == ["taxi_maxq__seed0"] and not again.failed
    assert not (tmp_path / "f" / "taxi_maxq__seed0" / "error.txt").exists()


def test_compare_writes_the_right_numbers(pool_sweep):
    res = compare(pool_sweep.out)
    with open(pool_sweep.out / "compare.csv") as f:
        rows = {(r["group"], r["metric"]): r for r in csv.DictReader(f)}
    returns = [pool_sweep.summaries[f"taxi_maxq__seed{k}"]["eval"]["mean_return"] for k in (0, 1)]
    r = rows[("taxi_maxq", "mean_return")]
    assert int(r["n"]) == 2
    assert float(r["mean"]) == pytest.approx((returns[0] + returns[1]) / 2, abs=1e-12)
    assert float(r["std"]) == pytest.approx(abs(returns[0] - returns[1]) / np.sqrt(2), abs=1e-12)
    assert (r["ci_low"], r["ci_high"]) == ("", "")  # 2 seeds: no bootstrap interval
    assert {g for g, _ in rows} == {"taxi_maxq", "taxi_flat_q"}
    md = (pool_sweep.out / "compare.md").read_text()
    assert "| taxi_maxq | mean_return | 2 |" in md and "| n/a (2 seeds) |" in md
    assert "95% CI" in res["text"] and "n/a (2 seeds)" in res["text"]
    # the evaluation's setup is the same in every run: said once under the table, not tabulated
    assert res["constant"]["start_states"] == 300 and res["constant"]["eval_episodes"] == 300
    assert not [m for _, m in rows if m in ("start_states", "eval_episodes")]
    assert "Same in every run (not tabulated): " in md and "start_states = 300" in md.splitlines()[-1]
    assert res["text"].splitlines()[-1].startswith("Same in every run")
    assert (pool_sweep.out / "plots" / "mean_return.png").stat().st_size > 1000
    assert not (pool_sweep.out / "plots" / "start_states.png").exists()
    assert res["plots"]


def test_bootstrap_and_capacity_fraction(tmp_path):
    lo, hi = bootstrap_ci([1.0, 2.0, 3.0, 4.0])
    assert 1.0 <= lo < 2.5 < hi <= 4.0
    assert bootstrap_ci([5.0]) == (5.0, 5.0)
    assert bootstrap_ci([0.2, 0.3, 0.25]) == pytest.approx((0.2, 0.3))  # 3 seeds: the "95 %" interval is [min, max]
    tps = [0.2, 0.3, 0.25, 0.22]
    for seed, tp in enumerate(tps):  # AGV-like summaries: throughput over the bound
        d = tmp_path / f"agv_coop__seed{seed}"
        d.mkdir()
        (d / "summary.json").write_text(json.dumps({"eval": {"throughput": tp, "capacity_bound": 0.4, "ok": True}}))
    res = compare(tmp_path)
    rows = {r.metric: r for r in res["rows"]}
    assert rows["throughput/bound"].mean == pytest.approx(np.mean(tps) / 0.4)
    assert "ok" not in rows  # booleans are not numbers here
    assert "capacity_bound" not in rows and res["constant"] == {"capacity_bound": 0.4}
    r = rows["throughput"]  # 4 seeds: a bootstrap interval, seeded (the same every time), inside their range
    assert r.n == 4 and (r.ci_low, r.ci_high) == bootstrap_ci(tps) and min(tps) < r.ci_low < r.ci_high < max(tps)
    assert f"[{r.ci_low:.4g}, {r.ci_high:.4g}]" in res["text"]
    with open(tmp_path / "compare.csv") as f:
        row = next(x for x in csv.DictReader(f) if x["metric"] == "throughput")
    assert (float(row["ci_low"]), float(row["ci_high"])) == (r.ci_low, r.ci_high)
    for seed in range(2):  # every run the same (all optimal): the groups are tabulated, not an empty table
        d = tmp_path / "same" / f"taxi_maxq__seed{seed}"
        d.mkdir(parents=True)
        (d / "summary.json").write_text(json.dumps({"eval": {"mean_return": 7.93, "start_states": 300}}))
    res = compare(tmp_path / "same", plots=False)
    assert {(r.group, r.metric, r.n, r.mean) for r in res["rows"]} == {("taxi_maxq", "mean_return", 2, 7.93),
                                                                       ("taxi_maxq", "start_states", 2, 300)}
    assert res["constant"] == {} and "Same in every run" not in res["text"]


def test_partial_rerun_keeps_every_run_in_sweep_json(pool_sweep, tmp_path):
    """Running the same sweep directory with a subset of its configs / seeds (or one more
    seed) adds to sweep.json; it does not shrink it to that subset."""
    out = tmp_path / "partial"
    shutil.copytree(pool_sweep.out, out)
    before = json.loads((out / "sweep.json").read_text())
    assert before["runs"] == NAMES
    res = sw.sweep(CONFIGS[:1], [1], TINY, out=out, workers=1, progress=False, log=lambda m: None)
    assert res.ran == [] and res.skipped == ["taxi_maxq__seed1"]
    after = json.loads((out / "sweep.json").read_text())
    assert after["runs"] == NAMES and after["seeds"] == [0, 1] and after["configs"] == before["configs"]
    res = sw.sweep(CONFIGS[1:], [2], TINY, out=out, workers=1, progress=False, log=lambda m: None)
    assert res.ran == ["taxi_flat_q__seed2"]
    after = json.loads((out / "sweep.json").read_text())
    assert after["runs"] == NAMES + ["taxi_flat_q__seed2"] and after["seeds"] == [0, 1, 2]
    groups = {r.group: r.n for r in compare(out, plots=False)["rows"] if r.metric == "mean_return"}
    assert groups == {"taxi_maxq": 2, "taxi_flat_q": 3}


def test_plan_names_and_validation(tmp_path):
    out, jobs = sw.plan(CONFIGS[:1], [3, 4], ["learner.alpha=0.5,1.0", "budget.steps=1000"], out=tmp_path)
    assert [j.name for j in jobs] == [
        "taxi_maxq__learner.alpha-0.5__seed3", "taxi_maxq__learner.alpha-0.5__seed4",
        "taxi_maxq__learner.alpha-1.0__seed3", "taxi_maxq__learner.alpha-1.0__seed4",
    ]
    assert jobs[0].config["learner"]["alpha"] == 0.5 and jobs[0].config["budget"]["steps"] == 1000
    assert jobs[3].config["seed"] == 4 and jobs[3].group == "taxi_maxq__learner.alpha-1.0"
    # a config with its own fixed overrides (as scripts/reproduce_agv.py needs), next to a plain one
    _, jobs = sw.plan([(CONFIGS[0], ["learner.alpha=0.5"]), CONFIGS[0]], 1, ["budget.steps=1000"], out=tmp_path)
    assert [j.name for j in jobs] == ["taxi_maxq__learner.alpha-0.5__seed0", "taxi_maxq__seed0"]
    assert [j.config["learner"]["alpha"] for j in jobs] == [0.5, 1.0]
    with pytest.raises(sw.ConfigError, match="same name"):
        sw.plan([CONFIGS[0], CONFIGS[0]], 1)


def test_grid_values_split_outside_brackets_only(tmp_path):
    """A list is one value and several lists several points (it refused ``[..],[..]``)."""
    assert sw.parse_grid(["env.kwargs.part_mix=[0.4,0.3,0.3],[0.2,0.3,0.5]", "a=1,2", "b=[1,2]", "c={x: 1, y: [2,3]},{x: 4}"]) == [
        ("env.kwargs.part_mix", ["[0.4,0.3,0.3]", "[0.2,0.3,0.5]"]), ("a", ["1", "2"]), ("b", ["[1,2]"]),
        ("c", ["{x: 1, y: [2,3]}", "{x: 4}"]),
    ]
    with pytest.raises(ConfigError, match="a value given twice"):
        sw.parse_grid(["b=[1,2], [1,2]"])
    with pytest.raises(ConfigError, match=r"grid values '\[1,2\],3\]': unbalanced brackets"):
        sw.parse_grid(["b=[1,2],3]"])
    agv = Path(__file__).parent.parent / "configs" / "agv_fcfs.yaml"
    _, jobs = sw.plan([agv], 1, ["env.kwargs.part_mix=[0.5,0.5,0,0],[0.25,0.25,0.25,0.25]"], out=tmp_path)
    assert [j.config["env"]["kwargs"]["part_mix"] for j in jobs] == [[0.5, 0.5, 0, 0], [0.25] * 4]
    assert len({j.name for j in jobs}) == 2


@pytest.mark.parametrize(
    "args, message",
    [
        (["learner.alpha=0.5,2"], "learner.alpha"),
        (["nope.key=1"], "unknown config key"),
        (["seed=1,2"], "--seeds"),
    ],
)
def test_bad_grid_is_one_line_exit_2_before_anything_runs(tmp_path, capsys, args, message):
    out = tmp_path / "sw"
    rc = cli_main(["sweep", *map(str, CONFIGS), *args, "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and message in err[0], err
    assert not out.exists()


def test_changed_config_refuses_to_mix_runs(pool_sweep, capsys):
    rc = cli_main(["sweep", str(CONFIGS[0]), "--seeds", "2", "budget.steps=2000", "eval.every=500",
                   "logger.tensorboard=false", "--out", str(pool_sweep.out), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and "different config" in err[-1]


@pytest.mark.skipif(not sw.ray_available(), reason="Ray not installed (pip install 'deepmaxq[ray]')")
def test_ray_backend_equals_process_pool(pool_sweep, tmp_path):
    # one config x 2 seeds (Ray's start-up is most of the time): the pool's runs of it, exactly
    res = sw.sweep(CONFIGS[:1], 2, TINY, out=tmp_path / "ray", workers=2, backend="ray", progress=False, log=lambda m: None)
    assert not res.failed and list(res.summaries) == NAMES[:2]
    assert {n: _strip(s) for n, s in res.summaries.items()} == {n: _strip(pool_sweep.summaries[n]) for n in NAMES[:2]}
    for n in NAMES[:2]:
        assert {p.name for p in (tmp_path / "ray" / n).iterdir()} >= {"config.yaml", "metrics.jsonl", "summary.json"}


def test_run_saved_before_a_defaulted_key_existed_still_counts_as_finished(pool_sweep, tmp_path):
    """A finished run whose config.yaml lacks a key added since with a default (its value is
    that default) is the same config: reused, not refused; an unknown saved key is not."""
    out = tmp_path / "old"
    shutil.copytree(pool_sweep.out, out)
    name = NAMES[0]
    saved = out / name / "config.yaml"
    lines = saved.read_text().splitlines()
    assert any(line.strip() == "init_tilde: null" for line in lines)
    saved.write_text("\n".join(line for line in lines if line.strip() != "init_tilde: null") + "\n")
    again = sw.sweep(CONFIGS, 2, TINY, out=out, workers=1, progress=False, log=lambda m: None)
    assert again.ran == [] and name in again.skipped
    saved.write_text(saved.read_text().replace("learner:\n", "learner:\n  retired_key: 1\n", 1))
    with pytest.raises(sw.RunDirError, match="different config"):
        sw.sweep(CONFIGS, 2, TINY, out=out, workers=1, progress=False, log=lambda m: None)


def _children(pid: int) -> list[int]:
    """Live processes whose parent is ``pid`` (read from /proc)."""
    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            kids.append(int(stat.parent.name))
    return kids


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:  # gone meanwhile
        return b""


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads the worker processes from /proc")
def test_killed_sweep_stops_its_workers(tmp_path):
    # runs far too long to finish, four of them for two workers: two queued behind the two running
    cmd = [sys.executable, "-c", "import sys; from deepmaxq.cli import main; sys.exit(main())", "sweep",
           str(CONFIGS[0]), "--seeds", "4", "--workers", "2", "--out", str(tmp_path / "sw"),
           "budget.steps=100000000", "eval.every=100000000", "logger.tensorboard=false"]
    parent = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    workers: list[int] = []
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and len(workers) < 2:
            time.sleep(0.5)
            workers = [k for k in _children(parent.pid) if b"spawn_main" in _cmdline(k)]
        assert len(workers) == 2, "the sweep never started its two workers"
        while time.monotonic() < deadline and len(list((tmp_path / "sw").glob("*/config.yaml"))) < 2:
            time.sleep(0.5)  # both runs under way (a run writes its config.yaml first)
        parent.send_signal(signal.SIGTERM)
        assert parent.wait(timeout=30) == 128 + signal.SIGTERM
        assert "deepmaxq: interrupted by signal 15 (run the same command again" in parent.stderr.read()
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and any(_alive(w) for w in workers):
            time.sleep(0.2)
        assert not any(_alive(w) for w in workers), "workers still running after the sweep was killed"
        assert not list((tmp_path / "sw").glob("*/summary.json"))  # nothing counted as finished
    finally:
        for pid in [parent.pid, *workers]:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        parent.wait()
