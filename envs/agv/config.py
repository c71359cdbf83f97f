"""Every parameter of the AGV scheduling task in one dataclass; defaults are the paper's (Sec. 5.2).

Times are in simulated seconds. Travel, load and unload times come from a named *regime*
unless given explicitly:

=========  ===========  =========  ===========  ================================================
regime     travel_time  load_time  unload_time  meaning
=========  ===========  =========  ===========  ================================================
``fast``   0.1 s/cell   1 s        1 s          travel << assembly (the paper's Fig. 8): a mean
                                                material trip LD -> Di (21.1 cells) + load +
                                                unload = 4.1 s against a mean assembly of 24 s
``slow``   0.5 s/cell   7 s        7 s          travel + load/unload ~ mean assembly time (the
                                                paper's Fig. 9): the same trip takes 24.6 s
=========  ===========  =========  ===========  ================================================

(The mean material trip weighs LD -> D1..D4 = 6, 16, 36, 25 cells by the part mix; the mean
assembly time weighs 15, 24, 24, 30 s by the part mix: 24.0 s.) In ``fast`` four AGVs have
transport to spare (the capacity bound is the machines' and arrivals' 1/6 assembly per second)
while one AGV alone is transport-limited (bound 0.111/s); in ``slow`` the fleet's transport
capacity binds (bound 0.08/s). See ``envs/agv/bound.py``.

**The factory as data.** ``layout`` names the guide path (``envs/agv/layout.py``: ``"paper"``,
the default, the paper's 103-cell map with 4 stations; ``"loop:K"`` a generated loop with K
stations; or a map in the map format); its number of stations is M, the number of machines
and part types, and ``part_mix``, ``assembly_mean`` and ``assembly_var`` then have M entries.
``congestion=True`` lets at most one AGV stand on each path cell (the decks and docks excepted;
``envs/agv/sim.py`` states the rule and why it cannot deadlock). The defaults are the paper's
factory, and ``to_dict()`` leaves these two fields out while they have their default values,
so every config, checkpoint and simulator state written before they existed reads the same.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass, fields
from typing import Any, Mapping

from deepmaxq.envs.agv.layout import Layout, MapError, get_layout
from deepmaxq.errors import EnvError

N_TYPES = 4  # part types = machines = stations of the paper's factory; a config's own M: config.n_machines
TICK = 1e-6  # the simulator's clock counts whole microseconds; every duration is rounded to it

REGIMES: dict[str, dict[str, float]] = {
    "fast": {"travel_time": 0.1, "load_time": 1.0, "unload_time": 1.0},
    "slow": {"travel_time": 0.5, "load_time": 7.0, "unload_time": 7.0},
}


@dataclass(frozen=True)
class AGVConfig:
    """The AGV task. Build with ``AGVConfig()``, ``AGVConfig.fast(**kw)``, ``AGVConfig.slow(**kw)``
    or ``AGVConfig.from_dict(d)``; every field is validated on construction (:class:`EnvError`)."""

    regime: str = "fast"
    """Named travel regime, ``"fast"`` or ``"slow"``: supplies travel/load/unload times left at None."""
    n_agvs: int = 4
    """Number of AGVs (agents, 1..256); each carries one item at a time."""
    interarrival_mean: float = 4.0
    """Mean time between part arrivals at the warehouse (s)."""
    interarrival_var: float = 1.0
    """Variance of the inter-arrival time (s^2); the gap is uniform on mean -+ sqrt(3 var)."""
    part_mix: tuple[float, ...] = (0.20, 0.28, 0.22, 0.30)
    """Probability that an arriving part is of type 1..M (M entries, summing to 1)."""
    assembly_mean: tuple[float, ...] = (15.0, 24.0, 24.0, 30.0)
    """Mean assembly time of machine 1..M (s), before truncation."""
    assembly_var: tuple[float, ...] = (2.0, 2.0, 2.0, 2.0)
    """Variance of the assembly time of machine 1..M (s^2); a single number applies to all."""
    assembly_min: float = 1.0
    """Truncation: an assembly time is max(assembly_min, normal draw) (s)."""
    buffer_capacity: int = 3
    """Capacity of each machine's drop-off (input) and pick-up (output) buffer (the paper: 3; 1 for
    its flat-Q figure)."""
    warehouse_capacity: int = 10
    """Parts of each type the warehouse holds; an arrival that finds its type full is lost (counted)."""
    travel_time: float | None = None
    """Time to move one cell along the guide path (s); None: from the regime."""
    load_time: float | None = None
    """Time to load an item onto an AGV (s); None: from the regime."""
    unload_time: float | None = None
    """Time to unload an item from an AGV (s); None: from the regime."""
    wait_time: float = 1.0
    """Longest duration of the explicit Wait action (s); it ends earlier when the observation changes."""
    beta: float = 0.01
    """Continuous-time discount rate (1/s): a reward t seconds after a decision counts exp(-beta t)."""
    reward: str = "team"
    """``"team"``: every delivery pays +1 to every agent; ``"own"``: only to the AGV that delivered it."""
    layout: str = "paper"
    """The guide path: ``"paper"`` (the paper's map, 4 stations), ``"loop:K"`` (a loop with K stations;
    options ``:cross``, ``:gap=G``, ``:depth=D``), or a map in the format of ``envs/agv/layout.py``
    (a string with line breaks). Its number of stations is M, the number of machines."""
    congestion: bool = False
    """At most one AGV per path cell (LD, UD and the stations' Di, Pi hold any number); an AGV whose
    next cell is taken waits behind it. False: AGVs are points (the paper's model)."""

    # ------------------------------------------------------------------ construction
    @classmethod
    def fast(cls, **overrides: Any) -> "AGVConfig":
        """The fast-travel regime (travel much shorter than assembly; the paper's Fig. 8)."""
        return cls(**{"regime": "fast", **overrides})

    @classmethod
    def slow(cls, **overrides: Any) -> "AGVConfig":
        """The slow regime (travel + load/unload about the mean assembly time; the paper's Fig. 9)."""
        return cls(**{"regime": "slow", **overrides})

    @classmethod
    def factory8(cls, **overrides: Any) -> "AGVConfig":
        """The scaled factory: 8 machines on the loop ``loop:8:cross``, congested, 16 AGVs. Its
        parameters were fixed from the reasoning below before any rule or learner ran on it
        (``envs/agv/README.md``, "The 8-machine factory"; ``configs/factory8_*.yaml``).

        - **Layout** ``loop:8:cross`` (145 cells): the paper's shape with 8 stations, 4 below the
          top lane and 4 above the bottom lane, and a cross-link X -> Y in the middle. The
          cross-link splits the stations into a near half (1, 2, 7, 8: the least cycle LD -> Di ->
          Pi -> UD -> LD is 52 moves) and a far half (3..6: 78 moves), so, as on the paper's map,
          types differ in transport cost and where an AGV goes next matters.
        - **Machines**: two kinds, alternating so that each half has both: odd machines take 18 s,
          even ones 27 s (variance 2 s^2, the paper's), i.e. 1/18 and 1/27 jobs per second.
        - **Arrivals** load every machine to 90 % of its capacity: lambda_i = 0.9 / S_i = 0.05 /s
          (odd types) and 1/30 /s (even), 1/3 part per second in all: a mean gap of 3 s and the mix
          15 % (odd types) / 10 % (even). Gap variance 0.5625 s^2 = (0.75 s)^2 keeps the paper's
          coefficient of variation, 1/4. The flow bound is 1/3 assembly per second.
        - **Transport**: 0.4 s per cell, 3 s to load and to unload. The least AGV time per assembly
          is c_i = 2 (3 + 3) + 0.4 x (52 or 78) = 32.8 s (near) or 43.2 s (far), so carrying the
          whole flow takes K* = sum_i lambda_i c_i = 12.7 AGVs: transport binds below 13 AGVs (the
          bound is 0.122 /s with 4 AGVs, 0.225 /s with 8) and the flow bound holds from 13 on.
          16 AGVs have 26 % of transport to spare, which empty travel and queueing eat into;
          32 have 2.5 times the need. A mean material trip (25.4 cells = 10.2 s, + load + unload =
          16.2 s) is 3/4 of the mean assembly (21.6 s): between the paper's fast regime (1/6) and
          its slow one (about 1).
        - **Congestion** on: one AGV per path cell (decks and docks excepted), 16 AGVs on 145 cells.
        - Buffers 3, warehouse 10 per type, wait 1 s, beta 0.01 /s, the team reward: the paper's.
        """
        return cls(**{**FACTORY8, **overrides})

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None) -> "AGVConfig":
        """Build from a plain mapping (e.g. a yaml section); unknown keys are an error."""
        if d is None:
            return cls()
        if not isinstance(d, Mapping):
            raise EnvError(f"AGVConfig.from_dict: expected a mapping of field -> value, got {type(d).__name__}")
        allowed = [f.name for f in fields(cls)]
        unknown = sorted(set(d) - set(allowed))
        if unknown:
            raise EnvError(f"AGVConfig: unknown key(s) {unknown}; allowed keys are {allowed}")
        return cls(**dict(d))

    def to_dict(self) -> dict[str, Any]:
        """The resolved config as plain python (tuples as lists); ``from_dict`` inverts it."""
        d = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}
        for k in _OMITTED_AT_DEFAULT:  # the paper's factory reads as it did before these fields
            if d[k] == _FIELD_DEFAULTS[k]:
                del d[k]
        return d

    def __post_init__(self) -> None:
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen dataclass)
        if not isinstance(self.regime, str) or self.regime not in REGIMES:
            _bad("regime", f"must be one of {sorted(REGIMES)}", self.regime)
        for k, v in REGIMES[self.regime].items():
            if getattr(self, k) is None:
                set_(k, v)
        if not isinstance(self.layout, str):
            _bad("layout", "must be 'paper', 'loop:K' or a map (a string)", self.layout)
        try:
            floor = get_layout(self.layout)
        except MapError as e:
            raise FieldError("layout", f"is not a layout: {e}") from None
        if not isinstance(self.congestion, bool):
            _bad("congestion", "must be true or false", self.congestion)
        if self.congestion:
            cyc = floor.limited_cycle()
            if cyc:
                _bad("layout", "cannot be congested: its cells "
                     f"{', '.join(floor.name(v) for v in cyc[:8])}{' ...' if len(cyc) > 8 else ''} form a cycle "
                     "that passes no deck or dock (LD, UD, Di, Pi), so AGVs could block each other for ever",
                     self.layout if "\n" not in self.layout else "<map>")
        m = floor.n_stations
        set_("n_agvs", _int(self, "n_agvs", lo=1, hi=256))
        set_("buffer_capacity", _int(self, "buffer_capacity", lo=1, hi=100))
        set_("warehouse_capacity", _int(self, "warehouse_capacity", lo=1, hi=10**6))
        for k in ("travel_time", "load_time", "unload_time", "wait_time", "assembly_min"):
            v = _float(self, k)
            if not v >= TICK:
                _bad(k, f"must be a duration of at least {TICK} s (the clock's tick)", v)
            set_(k, v)
        mean = _float(self, "interarrival_mean")
        var = _float(self, "interarrival_var")
        if not mean > 0:
            _bad("interarrival_mean", "must be > 0", mean)
        if not var >= 0:
            _bad("interarrival_var", "must be >= 0", var)
        if var > mean * mean / 3 * (1 + 1e-12):  # not mean - sqrt(3 var) < 0: rounding refuses var = mean^2/3 itself
            _bad(
                "interarrival_var",
                f"is too large for interarrival_mean={mean}: the uniform gap mean -+ sqrt(3 var) "
                f"must not go below 0 (var <= mean^2/3 = {mean * mean / 3:g})",
                var,
            )
        set_("interarrival_mean", mean)
        set_("interarrival_var", var)
        mix = _vector(self, "part_mix", m, lo=0.0, allow_zero=True)
        total = sum(mix)
        if abs(total - 1.0) > 1e-6:
            _bad("part_mix", f"must sum to 1 (sums to {total:g})", self.part_mix)
        if abs(total - 1.0) > 1e-12:  # numpy's sampler allows ~1e-8, the check 1e-6: rescaled (a mix within 1e-12 stays as written)
            mix = tuple(x / total for x in mix)
        set_("part_mix", mix)
        set_("assembly_mean", _vector(self, "assembly_mean", m, lo=0.0, allow_zero=False))
        av = self.assembly_var
        if isinstance(av, numbers.Real) and not isinstance(av, bool):
            av = (float(av),) * m
            set_("assembly_var", av)
        set_("assembly_var", _vector(self, "assembly_var", m, lo=0.0, allow_zero=True))
        b = _float(self, "beta")
        if not b >= 0:
            _bad("beta", "must be >= 0 (a discount rate per second)", b)
        set_("beta", b)
        if not isinstance(self.reward, str) or self.reward not in ("team", "own"):
            _bad("reward", "must be 'team' or 'own'", self.reward)

    # ------------------------------------------------------------------ derived quantities
    @property
    def floor(self) -> Layout:
        """The compiled guide path of ``layout`` (shared between configs that name the same one)."""
        return get_layout(self.layout)

    @property
    def n_machines(self) -> int:
        """M: machines = part types = stations of the layout (4 on the paper's map)."""
        return get_layout(self.layout).n_stations

    @property
    def arrival_rate(self) -> float:
        """Parts arriving per second (all types)."""
        return 1.0 / self.interarrival_mean

    @property
    def interarrival_bounds(self) -> tuple[float, float]:
        """The interval ``[mean - sqrt(3 var), mean + sqrt(3 var)]`` the uniform inter-arrival gap is drawn from."""
        h = math.sqrt(3.0 * self.interarrival_var)
        return max(0.0, self.interarrival_mean - h), self.interarrival_mean + h

    def assembly_time_mean(self, i: int) -> float:
        """E[max(assembly_min, N(mu_i, var_i))] for machine i = 1..M (the truncated mean)."""
        mu, sd, lo = self.assembly_mean[i - 1], math.sqrt(self.assembly_var[i - 1]), self.assembly_min
        if sd == 0:
            return max(lo, mu)
        a = (lo - mu) / sd
        cdf = 0.5 * (1.0 + math.erf(a / math.sqrt(2.0)))
        pdf = math.exp(-0.5 * a * a) / math.sqrt(2.0 * math.pi)
        # E[max(lo, X)] = lo P(X < lo) + E[X; X >= lo] = lo Phi(a) + mu (1 - Phi(a)) + sd phi(a)
        return lo * cdf + mu * (1.0 - cdf) + sd * pdf


FACTORY8: dict[str, Any] = {
    "layout": "loop:8:cross",
    "congestion": True,
    "n_agvs": 16,
    "part_mix": (0.15, 0.10) * 4,
    "assembly_mean": (18.0, 27.0) * 4,
    "assembly_var": 2.0,
    "interarrival_mean": 3.0,
    "interarrival_var": 0.5625,
    "travel_time": 0.4,
    "load_time": 3.0,
    "unload_time": 3.0,
}
"""The fields of :meth:`AGVConfig.factory8` (the rest are the defaults); its docstring says why."""

_OMITTED_AT_DEFAULT = ("layout", "congestion")
_FIELD_DEFAULTS = {f.name: f.default for f in fields(AGVConfig)}


class FieldError(EnvError):
    """A bad :class:`AGVConfig` field: ``field`` names it and ``detail`` says what is wrong, so
    that a config error can name its key (``envs/agv/domain.py``)."""

    def __init__(self, field: str, detail: str):
        super().__init__(f"AGVConfig.{field} {detail}")
        self.field, self.detail = field, detail


def _bad(name: str, what: str, value: Any) -> None:
    raise FieldError(name, f"{what} (got {value!r})")


def _int(cfg: AGVConfig, name: str, lo: int, hi: int) -> int:
    v = getattr(cfg, name)
    if isinstance(v, bool) or not isinstance(v, numbers.Integral):
        if isinstance(v, float) and v.is_integer():
            v = int(v)
        else:
            _bad(name, f"must be an integer in [{lo}, {hi}]", v)
    if not lo <= v <= hi:
        _bad(name, f"must be an integer in [{lo}, {hi}]", v)
    return int(v)


def _float(cfg: AGVConfig, name: str) -> float:
    v = getattr(cfg, name)
    if isinstance(v, bool) or not isinstance(v, numbers.Real):
        _bad(name, "must be a number", v)
    v = float(v)
    if not math.isfinite(v):
        _bad(name, "must be finite", v)
    return v


def _vector(cfg: AGVConfig, name: str, m: int, lo: float, allow_zero: bool) -> tuple[float, ...]:
    v = getattr(cfg, name)
    if isinstance(v, (str, bytes)) or not hasattr(v, "__len__") or len(v) != m:
        where = "" if cfg.layout == "paper" else f" of layout {cfg.layout!r}" if "\n" not in cfg.layout else " of the map"
        _bad(name, f"must be a list of {m} numbers (one per part type / machine{where})", v)
    out = []
    for x in v:
        if isinstance(x, bool) or not isinstance(x, numbers.Real) or not math.isfinite(float(x)):
            _bad(name, f"must be a list of {m} finite numbers", v)
        x = float(x)
        if x < lo or (x == lo and not allow_zero):
            _bad(name, f"entries must be {'>=' if allow_zero else '>'} {lo:g}", v)
        out.append(x)
    return tuple(out)
