"""AGVConfig: the paper's defaults, the regimes, dict round trips, and one clear error per bad field."""

import math

import pytest

from deepmaxq.envs.agv.config import AGVConfig
from deepmaxq.errors import EnvError


def test_defaults_are_the_papers():
    c = AGVConfig()
    assert c.n_agvs == 4
    assert c.interarrival_mean == 4.0 and c.interarrival_var == 1.0
    lo, hi = c.interarrival_bounds
    assert lo == pytest.approx(4 - math.sqrt(3)) and hi == pytest.approx(4 + math.sqrt(3))
    # uniform on [lo, hi] has variance (hi - lo)^2 / 12
    assert (hi - lo) ** 2 / 12 == pytest.approx(1.0)
    assert c.part_mix == (0.20, 0.28, 0.22, 0.30)
    assert c.assembly_mean == (15.0, 24.0, 24.0, 30.0)
    assert c.assembly_var == (2.0, 2.0, 2.0, 2.0)
    assert c.buffer_capacity == 3
    assert c.regime == "fast" and c.reward == "team"


def test_regimes_fill_times_and_explicit_values_win():
    f, s = AGVConfig.fast(), AGVConfig.slow()
    assert (f.travel_time, f.load_time, f.unload_time) == (0.1, 1.0, 1.0)
    assert (s.travel_time, s.load_time, s.unload_time) == (0.5, 7.0, 7.0)
    assert AGVConfig(regime="slow") == s
    assert AGVConfig.slow(travel_time=0.3).travel_time == 0.3
    # slow: a mean material trip (LD -> Di weighted by the mix) + load + unload ~ mean assembly
    from deepmaxq.envs.agv.layout import LAYOUT

    trip = sum(p * LAYOUT.dist[LAYOUT.LD][d] for p, d in zip(s.part_mix, LAYOUT.drop))
    mean_asm = sum(p * m for p, m in zip(s.part_mix, s.assembly_mean))
    assert mean_asm == pytest.approx(24.0)
    assert abs(trip * s.travel_time + s.load_time + s.unload_time - mean_asm) < 0.05 * mean_asm
    assert trip * f.travel_time + f.load_time + f.unload_time < mean_asm / 5


def test_dict_round_trip_and_scalar_variance():
    c = AGVConfig.slow(n_agvs=2, reward="own", assembly_var=1.5)
    assert c.assembly_var == (1.5,) * 4
    d = c.to_dict()
    assert isinstance(d["part_mix"], list)
    assert AGVConfig.from_dict(d) == c
    assert AGVConfig.from_dict(None) == AGVConfig()
    assert AGVConfig.from_dict({"part_mix": [0.25, 0.25, 0.25, 0.25]}).part_mix == (0.25,) * 4


def test_from_dict_rejects_unknown_keys_and_non_mappings():
    with pytest.raises(EnvError, match=r"unknown key\(s\) \['speed'\].*allowed keys"):
        AGVConfig.from_dict({"speed": 3})
    with pytest.raises(EnvError, match="expected a mapping"):
        AGVConfig.from_dict([1, 2])


@pytest.mark.parametrize(
    "field,value,message",
    [
        ("regime", "medium", "regime must be one of"),
        ("n_agvs", 0, "n_agvs must be an integer"),
        ("n_agvs", 2.5, "n_agvs must be an integer"),
        ("n_agvs", True, "n_agvs must be an integer"),
        ("buffer_capacity", 0, "buffer_capacity must be an integer"),
        ("warehouse_capacity", -1, "warehouse_capacity must be an integer"),
        ("travel_time", 0.0, "travel_time must be a duration"),
        ("load_time", -1.0, "load_time must be a duration"),
        ("unload_time", "1", "unload_time must be a number"),
        ("wait_time", float("inf"), "wait_time must be finite"),
        ("assembly_min", 0.0, "assembly_min must be a duration"),
        ("interarrival_mean", 0.0, "interarrival_mean must be > 0"),
        ("interarrival_var", -0.1, "interarrival_var must be >= 0"),
        ("interarrival_var", 6.0, "interarrival_var is too large"),
        ("part_mix", (0.5, 0.5), "part_mix must be a list of 4"),
        ("part_mix", (0.5, 0.5, 0.5, 0.5), "part_mix must sum to 1"),
        ("part_mix", (1.2, -0.2, 0.0, 0.0), "part_mix entries must be >= 0"),
        ("assembly_mean", (15, 24, 24, 0), "assembly_mean entries must be > 0"),
        ("assembly_mean", "15,24,24,30", "assembly_mean must be a list of 4"),
        ("assembly_var", (1, 1, 1, -1), "assembly_var entries must be >= 0"),
        ("beta", -0.01, "beta must be >= 0"),
        ("reward", "shared", "reward must be 'team' or 'own'"),
    ],
)
def test_each_bad_field_is_named(field, value, message):
    with pytest.raises(EnvError, match=f"AGVConfig.{message}"):
        AGVConfig(**{field: value})


def test_truncated_assembly_mean():
    c = AGVConfig()
    assert c.assembly_time_mean(1) == pytest.approx(15.0, abs=1e-9)  # truncation at 1 s is ~50 sd away
    c2 = AGVConfig(assembly_mean=(1.0, 24, 24, 30), assembly_var=(1.0, 2, 2, 2), assembly_min=1.0)
    # E[max(mu, X)] for X ~ N(mu, 1) = mu + sd * phi(0) = 1 + 0.3989
    assert c2.assembly_time_mean(1) == pytest.approx(1 + 1 / math.sqrt(2 * math.pi))
    c3 = AGVConfig(assembly_var=(0.0, 2, 2, 2))
    assert c3.assembly_time_mean(1) == 15.0


def test_env_kwargs_read_scientific_numbers_and_errors_name_the_key():
    """``travel_time: 1e-1`` is a string to YAML 1.1 (the AGV domain said "must be a number");
    the config loader reads it as YAML 1.2 does. An error names its ``env.kwargs`` key, and an
    unknown key lists the domain's own keys (``claims``, ``root_state``) too."""
    from pathlib import Path

    from deepmaxq.envs.agv.domain import parse_kwargs
    from deepmaxq.errors import ConfigError
    from deepmaxq.experiments.config import load_config

    cfg = load_config(Path(__file__).parent.parent / "configs" / "agv_fcfs.yaml",
                      ["env.kwargs.travel_time=1e-1", "env.kwargs.n_agvs=1e1", "env.kwargs.interarrival_mean=4e0"])
    kw = parse_kwargs(cfg.env.kwargs)
    assert (kw.config.travel_time, kw.config.n_agvs, kw.config.interarrival_mean) == (0.1, 10, 4.0)
    with pytest.raises(ConfigError, match=r"^config key 'env.kwargs.claim': unknown for agv \(allowed: regime, .*, root_state, claims\)$"):
        parse_kwargs({"claim": "assemblies"})
    with pytest.raises(ConfigError, match=r"^config key 'env.kwargs.part_mix': must sum to 1 \(sums to 2\)"):
        parse_kwargs({"part_mix": [0.5, 0.5, 0.5, 0.5]})
    with pytest.raises(ConfigError, match=r"^config key 'env.kwargs.layout': is not a layout: unknown layout 'nope'"):
        parse_kwargs({"layout": "nope"})


def test_a_part_mix_within_rounding_of_one_is_made_exact():
    """A mix summing to 1 within 1e-6 is accepted; numpy's sampler allows ~1e-8, so the config
    rescales it (it crashed the first arrival). A mix that sums to 1.0 is kept as written."""
    from deepmaxq.envs.agv.rules import evaluate_rule

    cfg = AGVConfig(part_mix=[0.2, 0.28, 0.22, 0.3000001])
    assert abs(sum(cfg.part_mix) - 1.0) < 1e-15 and cfg.part_mix[3] > 0.3
    assert evaluate_rule(cfg, "fcfs", 200.0, seed=0)["delivered"] > 0
    assert AGVConfig().part_mix == (0.20, 0.28, 0.22, 0.30)


def test_a_map_in_a_runs_config_yaml_is_a_block_that_reads_back():
    """A run's config.yaml writes a multi-line ``layout`` as a ``|`` block (it was one quoted line
    with a blank line between rows), and reads back to the same string."""
    from pathlib import Path

    from deepmaxq.envs.agv.layout import loop_map
    from deepmaxq.experiments.config import dump_config, load_config, load_yaml, read_yaml

    raw = read_yaml(Path(__file__).parent.parent / "configs" / "agv_fcfs.yaml")
    layout = "# three machines\n" + loop_map(3) + "\n"
    raw["env"]["kwargs"].update(layout=layout, part_mix=[0.4, 0.3, 0.3], assembly_mean=[15, 20, 25], assembly_var=2)
    text = dump_config(load_config(data=raw))
    assert "    layout: |" in text and "\n      # three machines\n      LD>" in text
    assert load_yaml(text)["env"]["kwargs"]["layout"] == layout


def test_a_layout_read_from_a_file_is_kept_in_the_run(tmp_path, monkeypatch):
    """``layout: !file my.map`` reads the map (relative to the config file; in an override, to the
    working directory), so the run's config holds the map itself; a file that is not there is
    one ConfigError naming it."""
    from deepmaxq.envs.agv.layout import loop_map, parse_map
    from deepmaxq.errors import ConfigError
    from deepmaxq.experiments.config import dump_config, load_config, load_yaml

    text = "# three machines\n" + loop_map(3) + "\n"
    (tmp_path / "maps").mkdir()
    (tmp_path / "maps" / "my.map").write_text(text)
    (tmp_path / "c.yaml").write_text("env:\n  id: agv\n  kwargs:\n    layout: !file maps/my.map\n"
                                     "    part_mix: [0.4, 0.3, 0.3]\n    assembly_mean: [15, 20, 25]\n    assembly_var: 2\n"
                                     "learner: {name: rule, rule: fcfs}\nbudget: {sim_time: 100}\n")
    cfg = load_config(tmp_path / "c.yaml")
    assert cfg.env.kwargs["layout"] == text and load_yaml(dump_config(cfg))["env"]["kwargs"]["layout"] == text
    assert AGVConfig(layout=cfg.env.kwargs["layout"], part_mix=[0.4, 0.3, 0.3], assembly_mean=[15, 20, 25], assembly_var=2).floor == parse_map(text)
    monkeypatch.chdir(tmp_path / "maps")
    assert load_config(tmp_path / "c.yaml", ["env.kwargs.layout=!file my.map"]).env.kwargs["layout"] == text
    with pytest.raises(ConfigError, match=r"^override 'env.kwargs.layout=!file none.map': !file 'none.map' \(line 1\): "
                                          r"cannot read '.*none.map' \(No such file or directory\)$"):
        load_config(tmp_path / "c.yaml", ["env.kwargs.layout=!file none.map"])
    with pytest.raises(ConfigError, match=r"^override 'env.kwargs.layout=!file \[a, b\]': expected a scalar node"):
        load_config(tmp_path / "c.yaml", ["env.kwargs.layout=!file [a, b]"])
    (tmp_path / "c.yaml").write_text((tmp_path / "c.yaml").read_text().replace("maps/my.map", "maps/none.map"))
    with pytest.raises(ConfigError, match=r"^!file 'maps/none.map' \(line 4\): cannot read"):
        load_config(tmp_path / "c.yaml")
