"""scripts/scale_agv.py --quick: every method runs on every fleet it is meant for, is scored on
the rules' evaluation stream, and the table, the figures and the stated budget come out."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from script_util import load_script

ROOT = Path(__file__).resolve().parent.parent


def test_scale_script_quick(tmp_path):
    out = tmp_path / "scale"
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "scale_agv.py"), "--quick", "--out", str(out)],
                         check=True, capture_output=True, text=True, cwd=tmp_path)
    assert "Budget: 200 simulated s of learning per run, 200 s greedy evaluations; seeds 0..k-1" in res.stdout
    runs = json.loads((out / "results.json").read_text())["runs"]
    sys.path.insert(0, str(ROOT / "scripts"))
    from scale_agv import COSTLY, METHODS, PAPER

    assert set(runs) == {PAPER, "2", "3"}
    assert set(runs[PAPER]) == set(runs["2"]) == set(METHODS)
    assert set(runs["3"]) == set(METHODS) - COSTLY  # the costly learners run the fleets of --costly-n only
    assert runs[PAPER]["NSF"][0]["bound"] == 1 / 6  # the paper's factory, fast travel
    for per in runs.values():
        for label, rs in per.items():
            assert len(rs) == 1 and rs[0]["cpu_per_1000"] > 0 and 0 <= rs[0]["throughput"] <= 2 * rs[0]["bound"]
            assert (rs[0]["size"] > 0) == (label not in ("FCFS", "HQF", "NSF"))
    # the rules are scored exactly as evaluate_rule scores them on the evaluation stream EVAL_SEED + seed
    from deepmaxq.domain import EVAL_SEED
    from deepmaxq.envs.agv.config import AGVConfig
    from deepmaxq.envs.agv.rules import evaluate_rule

    assert runs["3"]["NSF"][0]["throughput"] == evaluate_rule(AGVConfig.factory8(n_agvs=3), "nsf", 200.0, EVAL_SEED)["throughput"]
    table = (out / "table.md").read_text()
    assert table.count("\n") == 2 + 2 * len(METHODS) + len(METHODS) - len(COSTLY)
    assert (out / "throughput.png").stat().st_size > 10_000 and (out / "cost.png").stat().st_size > 10_000
    # paired by seed: every coop learner of a fleet against its best rule, best deep baseline and selfish
    pairs = (out / "paired.md").read_text()
    coop = [x for x in METHODS if x.startswith("coop")]
    assert pairs.count(f"| {PAPER} | coop") == pairs.count("| 2 | coop") == 3 * len(coop)
    assert pairs.count("| 3 | coop") == 3 * (len(coop) - len(COSTLY))
    nsf = runs["3"]["NSF"][0]["throughput"]
    best_rule = max(("FCFS", "HQF", "NSF"), key=lambda x: runs["3"][x][0]["throughput"])
    d = runs["3"]["coop MAXQ (same)"][0]["throughput"] - runs["3"][best_rule][0]["throughput"]
    assert f"| 3 | coop MAXQ (same) | best rule ({best_rule}) | 1 | {d:.4f} ± 0.0000 | {int(d > 0)} of 1 |" in pairs, pairs
    # --replot --with: another run's rows join the table (here a copy of this run with its fleet 3 renamed 5)
    other = json.loads((out / "results.json").read_text())
    other["runs"] = {"5": other["runs"]["3"]}
    (tmp_path / "other.json").write_text(json.dumps(other))
    subprocess.run([sys.executable, str(ROOT / "scripts" / "scale_agv.py"), "--replot", "--out", str(out), "--img",
                    str(out / "throughput.png"), "--cost-img", str(out / "cost.png"), "--with", str(tmp_path / "other.json")],
                   check=True, capture_output=True, cwd=tmp_path)
    merged = (out / "table.md").read_text()
    assert merged.startswith(table) and merged.count("| 5 | ") == len(METHODS) - len(COSTLY)
    # --with a method's other seeds: they join its row (a seed already there is kept, not doubled)
    more = json.loads((out / "results.json").read_text())
    more["runs"] = {"3": {"NSF": [dict(runs["3"]["NSF"][0], seed=1, throughput=nsf + 0.5), runs["3"]["NSF"][0]]}}
    (tmp_path / "more.json").write_text(json.dumps(more))
    subprocess.run([sys.executable, str(ROOT / "scripts" / "scale_agv.py"), "--replot", "--out", str(out), "--img",
                    str(out / "throughput.png"), "--cost-img", str(out / "cost.png"), "--with", str(tmp_path / "more.json")],
                   check=True, capture_output=True, cwd=tmp_path)
    row = next(line for line in (out / "table.md").read_text().splitlines() if line.startswith("| 3 | ") and "| NSF |" in line)
    assert f"| NSF | 2 | {nsf + 0.25:.4f} ± " in row


@pytest.mark.parametrize("args, message", [
    (["--methods", "BOGUS"], "invalid choice: 'BOGUS'"),
    (["--n", "4", "0"], "--n 0: AGVConfig.n_agvs must be an integer in [1, 256]"),
    (["--quick", "--seeds", "3"], "--quick sets --seeds itself"),
    (["--seeds", "0"], "--seeds and --costly-seeds must be >= 1"),
    (["--eval-horizon", "-5"], "--sim-time and --eval-horizon must be > 0"),
])
def test_bad_arguments_are_one_line_before_anything_runs(tmp_path, capsys, args, message):
    """(--n 0 trained the n=4 rows first, then raised; --quick dropped the sizes given with it.)"""
    scale = load_script("scale_agv")
    with pytest.raises(SystemExit) as e:
        scale.main([*args, "--out", str(tmp_path / "out")])
    assert e.value.code == 2 and message in capsys.readouterr().err.splitlines()[-1]
    assert not (tmp_path / "out").exists()
