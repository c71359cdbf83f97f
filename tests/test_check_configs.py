"""scripts/check_configs.py: every shipped learner config declares what it achieves
(configs/expectations.yaml) and the script checks it on seeds no setting was chosen on."""

from pathlib import Path

import pytest
import yaml
from script_util import load_script

ROOT = Path(__file__).resolve().parent.parent


def test_every_shipped_learner_config_declares_an_expectation():
    table = yaml.safe_load((ROOT / "configs" / "expectations.yaml").read_text())
    learners = {p.name for p in (ROOT / "configs").glob("*.yaml")
                if p.name != "expectations.yaml" and yaml.safe_load(p.read_text())["learner"]["name"] != "rule"}
    missing = sorted(learners - set(table))
    assert missing == [], f"configs without an expectation: {missing}"


def test_quick_check_trains_on_unseen_seeds_and_reports_a_table(tmp_path, capsys):
    mod = load_script("check_configs")
    assert mod.main(["--quick", "--runs", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "| taxi_maxq.yaml | 2/2 | mean_return | 7.93" in out
    assert sorted(p.name for p in (tmp_path / "taxi_maxq").iterdir() if p.is_dir()) == [
        "taxi_maxq__budget.steps-15000__logger.tensorboard-false__seed10",
        "taxi_maxq__budget.steps-15000__logger.tensorboard-false__seed11",
    ]


@pytest.mark.slow
def test_every_config_meets_its_expectation():
    assert load_script("check_configs").main(["--workers", "2"]) == 0


def test_a_labelled_row_scores_a_config_and_its_rules_on_the_same_changed_world(tmp_path, capsys):
    """A row with ``config`` + ``overrides`` trains the config and its rules with the overrides;
    ``mean_at_least`` compares the means (MAXQ-Q is far ahead of flat Q after 3,000 Taxi steps;
    flat Q is not ahead of MAXQ-Q)."""
    table = tmp_path / "table.yaml"
    table.write_text(yaml.safe_dump({
        "maxq, short": {"config": "taxi_maxq.yaml", "overrides": ["budget.steps=3000"], "seeds": 2,
                        "expect": {"mean_return": {"mean_at_least": ["taxi_flat_q.yaml"]}}},
        "flat, short": {"config": "taxi_flat_q.yaml", "overrides": ["budget.steps=3000"], "seeds": 2,
                        "expect": {"mean_return": {"mean_at_least": ["taxi_maxq.yaml"]}}},
    }))
    mod = load_script("check_configs")
    runs = tmp_path / "runs"
    assert mod.main(["maxq, short", "--table", str(table), "--runs", str(runs)]) == 0
    assert mod.main(["flat, short", "--table", str(table), "--runs", str(runs)]) == 1
    out = capsys.readouterr().out
    assert "| maxq, short | 2/2 | mean_return |" in out and "| flat, short | 0/2 | mean_return |" in out
    assert {p.name for p in (runs / "taxi_flat_q").iterdir() if p.is_dir()} == {
        f"taxi_flat_q__budget.steps-3000__logger.tensorboard-false__seed{s}" for s in (10, 11)}
