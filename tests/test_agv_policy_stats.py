"""scripts/agv_policy_stats.py on a short slow-travel coop run: its counts add up."""

from __future__ import annotations

from pathlib import Path

from script_util import load_script

from deepmaxq.experiments.config import load_config
from deepmaxq.experiments.run import train

ROOT = Path(__file__).resolve().parent.parent


def test_every_delivery_is_one_da_success_and_every_start_is_counted(tmp_path, capsys):
    cfg = load_config(ROOT / "configs" / "agv_slow_coop_shared.yaml",
                      ["budget.sim_time=8000", "eval.every=8000", "eval.horizon=500", "logger.tensorboard=false"])
    train(cfg, out=tmp_path / "run", progress=False)
    mod = load_script("agv_policy_stats")
    st = mod.policy_stats(tmp_path / "run", horizon=2000.0)
    assert st["delivered"] > 0 and st["sim_time"] >= 2000.0
    # only an AGV's own Unload at UD delivers, and that is DAi's success event
    assert sum(n for k, n in st["succeeded"].items() if k.startswith("DA")) == st["delivered"]
    assert sum(st["choices"].values()) == sum(st["started"].values())
    assert 0 < st["moves"]["shortest"] <= st["moves"]["made"]  # no route beats a shortest path
    for name, n in st["started"].items():
        ended = st["succeeded"][name] + st["unfinished"][name]
        if name == "Wait":  # a primitive: chosen, never entered
            assert ended == 0
        else:  # at most one trip per AGV still running when the horizon ends
            assert n - cfg.env.kwargs["n_agvs"] <= ended <= n, name
    mod.main([str(tmp_path / "run"), "--horizon", "1000", "--top", "3"])
    out = capsys.readouterr().out
    assert out.startswith("throughput ") and "DA trips ended unfinished:" in out and "% detour" in out
