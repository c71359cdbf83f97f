"""scripts/reproduce_agv.py --quick end to end: one sweep, every figure's PNG and table row."""

from __future__ import annotations

import json
import re
from pathlib import Path

from script_util import load_script


def test_quick_reproduction_writes_every_figure_and_row(tmp_path, capsys):
    mod = load_script("reproduce_agv")
    runs, img = tmp_path / "runs", tmp_path / "img"
    mod.main(["--quick", "--seeds", "1", "--workers", "1", "--runs", str(runs), "--img", str(img)])
    out = capsys.readouterr().out
    for fig in mod.FIGURES:
        assert (img / f"agv_{fig}_quick.png").stat().st_size > 1000
    rows = [r for r in out.splitlines() if r.startswith("| ") and r.split(" | ")[0][2:] in mod.FIGURES]
    expected = [(fig, label) for fig, items in mod.FIGURES.items() for label, _, _ in items]
    expected += [(fig, rule) for fig, cs in mod.RULES.items() for rule in ("FCFS", "HQF", "NSF") if cs]
    got = [(cells[1], cells[2]) for cells in (re.split(r"\s*\|\s*", r) for r in rows)]
    assert sorted(got) == sorted(expected)
    for r in rows:
        cells = re.split(r"\s*\|\s*", r)
        tp, bound = float(cells[3].split(" ± ")[0]), float(cells[5])
        assert 0.0 <= tp <= 1.5 * bound  # a short evaluation can pass the long-run bound a little
        if cells[2] not in ("FCFS", "HQF", "NSF"):
            assert int(cells[6].replace(",", "")) > 0  # tabular values per learner
    # every run went through the sweep: one directory per (config, overrides, seed) with a summary
    sweep = json.loads((runs / "quick" / "sweep.json").read_text())
    assert all((runs / "quick" / name / "summary.json").is_file() for name in sweep["runs"])
    assert "agv_flat__env.kwargs.n_agvs-1__seed0" in sweep["runs"]
    # a second call reuses the finished runs and prints the same table
    mod.main(["--quick", "--seeds", "1", "--workers", "1", "--runs", str(runs), "--img", str(img)])
    assert [r for r in capsys.readouterr().out.splitlines() if r in rows] == rows
