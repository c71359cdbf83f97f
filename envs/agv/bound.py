"""The capacity bound: the most throughput any dispatcher can reach, from the config alone.

Unit: assemblies delivered per simulated second (the same unit as ``AGVSim.throughput()``).

Derivation. Let ``x_i`` be the long-run rate at which assemblies of type i are delivered.

1. **Arrivals.** Parts of type i arrive at rate ``lambda_i = p_i / E[gap]`` (lost ones are lost),
   and every delivered assembly of type i consumed one of them: ``x_i <= lambda_i``.
2. **Machines.** Machine i works on one part at a time and each job lasts ``E[S_i] =
   E[max(assembly_min, N(mu_i, var_i))]`` on average (computed exactly, see
   :meth:`AGVConfig.assembly_time_mean`), so it completes at most ``mu_i = 1 / E[S_i]`` jobs per
   second: ``x_i <= mu_i``.
3. **Transport.** An assembly of type i costs the fleet at least ``c_i`` seconds of AGV time,
   made of four disjoint pieces of some AGV's timeline:

   - the material trip: load part i at LD, drive loaded LD -> Di (at least ``d(LD, Di)`` moves:
     a part i can only be unloaded at Di), unload;
   - the empty drive after that unload to wherever the AGV next loads (LD or some Pj), at least
     ``min_Y d(Di, Y)`` moves (which is Di -> Pi here);
   - the assembly trip: load at Pi, drive loaded Pi -> UD (``d(Pi, UD)`` moves), unload;
   - the empty drive after that unload to the next load point, at least ``min_Y d(UD, Y)``
     (UD -> LD here).

   So ``c_i = 2 (load_time + unload_time) + travel_time * (d(LD,Di) + min_Y d(Di,Y) + d(Pi,UD)
   + min_Y d(UD,Y))``. Each of ``K`` AGVs supplies one second of time per second:
   ``sum_i c_i x_i <= K``. (This is the minimum cycle: an AGV that serves only type i needs
   exactly ``c_i`` per assembly when it never waits.)

The bound is the linear programme ``max sum_i x_i`` subject to ``0 <= x_i <= min(lambda_i,
mu_i)`` and ``sum_i c_i x_i <= K``; it is a fractional knapsack, solved exactly by filling the
types in order of increasing ``c_i``. Where transport does not bind, it is the textbook
``sum_i min(lambda_i, mu_i)``. It is an upper bound on the long-run throughput of *every* policy
(it ignores buffer blocking, waiting and the time to start up from an empty shop, which is why
any real dispatcher stays strictly below it).

**Any factory.** Nothing above is particular to the paper's map: i runs over the M machines of
the config's layout, the distances are that layout's, and ``min_Y`` over its ``LD`` and
``P1..PM``. **With congestion** it remains an upper bound, but a looser one: an AGV waiting for
a cell spends fleet time that ``c_i`` does not count (``c_i`` is the least time of an AGV that
never waits), so congestion only lowers what a dispatcher can reach; the bound is what the
fleet could do if it never queued.
"""

from __future__ import annotations

from deepmaxq.envs.agv.config import AGVConfig
from deepmaxq.envs.agv.layout import Layout


def _floor(config: AGVConfig, layout: Layout | None) -> Layout:
    """The layout to bound on: the config's own (None), or ``layout`` if it has as many stations."""
    if layout is None:
        return config.floor
    if layout.n_stations != config.n_machines:
        raise ValueError(f"layout has {layout.n_stations} stations but the config {config.n_machines} machines")
    return layout


def transport_cost(config: AGVConfig, layout: Layout | None = None) -> list[float]:
    """``c_i``: the fleet seconds one assembly of type i = 1..M needs at least (index i-1), on the
    config's own layout (or ``layout``, one with as many stations)."""
    layout = _floor(config, layout)
    d = layout.dist
    loads = [layout.LD, *layout.pick]
    out = []
    for i in range(layout.n_stations):
        D, P = layout.drop[i], layout.pick[i]
        moves = d[layout.LD][D] + min(d[D][y] for y in loads) + d[P][layout.UD] + min(d[layout.UD][y] for y in loads)
        out.append(2 * (config.load_time + config.unload_time) + config.travel_time * moves)
    return out


def capacity_bound_details(config: AGVConfig, layout: Layout | None = None) -> dict:
    """The bound and its ingredients: per-type arrival, machine and transport limits."""
    layout = _floor(config, layout)
    m = layout.n_stations
    lam = [p / config.interarrival_mean for p in config.part_mix]
    mu = [1.0 / config.assembly_time_mean(i) for i in range(1, m + 1)]
    cap = [min(a, b) for a, b in zip(lam, mu)]
    c = transport_cost(config, layout)
    budget = float(config.n_agvs)
    x = [0.0] * m
    for i in sorted(range(m), key=lambda k: (c[k], k)):
        take = min(cap[i], budget / c[i])
        x[i] = take
        budget -= take * c[i]
    flow = sum(cap)
    bound = sum(x)
    return {
        "capacity_bound": bound,
        "arrival_rate": lam,
        "machine_rate": mu,
        "type_limit": cap,
        "transport_cost": c,
        "type_rate": x,
        "flow_bound": flow,
        "transport_binds": bound < flow - 1e-12,
        "congestion": config.congestion,  # True: an upper bound that ignores queueing (module docstring)
    }


def capacity_bound(config: AGVConfig, layout: Layout | None = None) -> float:
    """The most assemblies per simulated second any dispatcher can deliver (see module docstring)."""
    return capacity_bound_details(config, layout)["capacity_bound"]
