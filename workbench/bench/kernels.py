"""`workbench bench kernels`: median time per call of the geometry kernels the planner calls most, one process.

Inputs are seeded chart points near the compartments' configurations; pairs for distances are 0.05 rad apart in u
(a typical planner edge). Each call is timed on its own with perf_counter_ns; the median over `repeats` calls is
reported in microseconds.

Collision rows: `collision_free` is the checker's answer (sphere checker first, coal when it cannot tell) on the
states of the collision-free ones among the 32-state edges, `collision_free_coal` coal alone on the same states (the
figure before the sphere checker), `collision_free_mixed` the checker on the chart samples themselves (most of them
in collision); `fast_check_one` and `fast_check_batch32_per_state` the sphere kernel alone. Each collision_free row
also records `coal_fraction` (states that needed coal) and `free_fraction`.

Rates along planner edges (`edge_rates`): the planning spaces' own edge checks (`space.edge_valid`: curve points,
limits, collision) on edges from valid states towards random samples at the space's range, states validated per
second of this process's CPU time (one core; robust to other load on the machine), with the fast checker and with
coal alone, and the fraction of those states that still needed coal.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from workbench.collision import CollisionChecker
from workbench.geometry.names import MEASURES, REPRESENTATIONS
from workbench.kernels import spheres as sphere_kernels
from workbench.workspace import Workspace

KERNELS = ("phi", "phi_dphi", "project", "project_batch32_per_state", "tangent_basis", "inverse_retract",
           "explicit_distance_euclidean", "explicit_distance_kinetic", "implicit_distance_euclidean",
           "implicit_distance_kinetic", "valid", "valid_batch_per_state", "collision_free", "collision_free_coal",
           "collision_free_mixed", "fast_check_one", "fast_check_batch32_per_state")


def _median_us(fn: Callable[[int], object], n: int, per: int = 1) -> float:
    times = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter_ns()
        fn(i)
        times[i] = (time.perf_counter_ns() - t0) / 1e3 / per
    return float(np.median(times))


def run(ws: Workspace, repeats: int = 2000, seed: int = 0, planner_edges: int = 300) -> dict:
    """Median microseconds per call of every kernel in KERNELS ({name: {"median_us": ...}}), then the rates along
    planner edges of `edge_rates` (plain numbers, `planner_edges` edges per representation; 0 skips them)."""
    rng = np.random.default_rng(seed)
    ex, im = ws.explicit, ws.implicit
    U = ex.sample(rng, 256)
    pairs = []
    for u in U:
        for _ in range(20):
            v = u + 0.05 * rng.standard_normal(8) / np.sqrt(8)
            if ex.is_valid(v) and ex.is_valid(0.5 * (u + v)):
                pairs.append((u, v))
                break
    Qa = np.array([ex.phi(a) for a, _ in pairs])
    Qb = np.array([ex.phi(b) for _, b in pairs])
    noisy = Qa + 1e-2 * rng.standard_normal(Qa.shape)
    noisy_blocks = [noisy[(k + np.arange(32)) % len(noisy)] for k in range(len(noisy))]  # 32 states per call
    edges = [np.linspace(qa, qb, 32) for qa, qb in zip(Qa, Qb, strict=True)]
    m = len(pairs)
    geo = {(r, g): ws.geometry(r, g) for r in REPRESENTATIONS for g in MEASURES}
    checker = ws.collision
    Qfree = np.concatenate([e for e in edges if checker.valid_batch(e).all()])  # states of collision-free edges
    _ = checker.fast_model
    fast_args = checker.fast_model.args
    g = checker.fast_model.geometry
    scratch = sphere_kernels.checker_scratch(g.placements, g.sph_local, g.body_info, g.box_local)
    kernels: dict[str, tuple[Callable[[int], object], int]] = {
        "phi": (lambda i: ex.try_phi(U[i % len(U)]), 1),
        "phi_dphi": (lambda i: ex.phi_dphi(U[i % len(U)]), 1),
        "project": (lambda i: im.project(noisy[i % m]), 1),
        "project_batch32_per_state": (lambda i: im.project_batch(noisy_blocks[i % m]), 32),
        "tangent_basis": (lambda i: im.tangent_basis(Qa[i % m]), 1),
        "inverse_retract": (lambda i: im.inverse_retract(Qa[i % m], Qb[i % m]), 1),
        "explicit_distance_euclidean": (lambda i: geo["explicit", "euclidean"].distance(*pairs[i % m]), 1),
        "explicit_distance_kinetic": (lambda i: geo["explicit", "kinetic"].distance(*pairs[i % m]), 1),
        "implicit_distance_euclidean": (lambda i: geo["implicit", "euclidean"].distance(Qa[i % m], Qb[i % m]), 1),
        "implicit_distance_kinetic": (lambda i: geo["implicit", "kinetic"].distance(Qa[i % m], Qb[i % m]), 1),
        "valid": (lambda i: checker.valid(Qa[i % m]), 1),
        "valid_batch_per_state": (lambda i: checker.valid_batch(edges[i % m]), 32),
        "collision_free": (lambda i: checker.collision_free(Qfree[i % len(Qfree)]), 1),
        "collision_free_coal": (lambda i: checker.coal_free(Qfree[i % len(Qfree)]), 1),
        "collision_free_mixed": (lambda i: checker.collision_free(Qa[i % m]), 1),
        "fast_check_one": (lambda i: sphere_kernels.certainly_free_one(Qa[i % m], *fast_args, *scratch), 1),
        "fast_check_batch32_per_state": (lambda i: sphere_kernels.certainly_free_batch(edges[i % m], *fast_args), 32),
    }
    out = {}
    for name in KERNELS:
        fn, per = kernels[name]
        for i in range(min(50, repeats)):  # warm up
            fn(i)
        n = repeats if per == 1 else max(50, repeats // 16)
        out[name] = {"median_us": _median_us(fn, n, per)}
    for name, Q in (("collision_free", Qfree), ("collision_free_mixed", Qa)):
        checker.reset_fast_stats()
        free = sum(checker.collision_free(q) for q in Q)
        out[name]["coal_fraction"] = checker.fast_stats["coal"] / len(Q)
        out[name]["free_fraction"] = free / len(Q)
    if planner_edges:
        out.update(edge_rates(ws, edges=planner_edges, seed=seed))
    return out


def _coarse_to_fine(n: int) -> np.ndarray:
    """Indices 0..n-1 of a sorted edge in bisection order: the end, the midpoint, the quarter points, ..."""
    order, seen, step = [n - 1], {0, n - 1}, n - 1
    while step > 1:
        step = max(1, step // 2)
        for i in range(step, n - 1, step):
            if i not in seen:
                seen.add(i)
                order.append(i)
    return np.array(order + [i for i in range(n) if i not in seen and i != 0], dtype=int)


def edge_rates(ws: Workspace, edges: int = 300, seed: int = 0) -> dict[str, float]:
    """States validated per second along planner edges of each representation (Euclidean metric), with the fast
    checker (`edge_states_per_second_<repr>`) and with coal alone (`..._coal`), the CPU microseconds per edge with the
    fast checker (`edge_microseconds_<repr>`: the same seeded edges whatever the checker decides, so comparable
    across commits where the states examined before an edge's first collision are not), and the fraction of
    validated states that needed coal (`coal_fraction_<repr>`). The same seeded edges are checked both ways.

    `edge_states_per_second_*` times the planning space's edge check (curve points by phi or projection, then
    collision), one Python call an edge as post-processing makes them; `edge_states_per_second_*_compiled` the same
    edges through the planner's compiled edge check (`GRRTStar.edges_free`, the one its compiled loops call, all
    edges in one call, end configurations given as the planner keeps them at its nodes), and
    `compiled_agreement_*` the fraction of edges on which the two agree (1.0: every one) and
    `compiled_state_count_ratio_*` the ratio of the states they count (1.0: the same states);
    `edge_collision_states_per_second_*` the collision part alone, `CollisionChecker.edge_valid` on the same edges'
    precomputed states (coarse to fine order is the planner's; counted: states examined before an edge's first
    collision)."""
    from workbench.planning.grrt import GRRTStar, PlannerSettings
    from workbench.planning.space import make_space

    out: dict[str, float] = {}
    for representation in REPRESENTATIONS:
        geometry = ws.geometry(representation, "euclidean")
        rng = np.random.default_rng(seed)
        space = make_space(geometry, ws.collision, seed=seed, bound_samples=30)
        pairs = []
        while len(pairs) < edges:
            x = space.sample_uniform(rng)
            y = space.sample_uniform(rng)
            if x is None or y is None or not space.point_valid(x):
                continue
            z = space.steer(x, y, space.default_range)
            if z is not None:
                pairs.append((x, z))
        states = [Q for Q in (space.edge_states(x, z) for x, z in pairs) if Q is not None]
        states = [Q[_coarse_to_fine(len(Q))] for Q in states]
        for label, checker in (("", ws.collision), ("_coal", CollisionChecker(ws.robot, fast=False))):
            checker.edge_valid(states[0])
            checker.reset_fast_stats()
            t0 = time.process_time()
            for Q in states:
                checker.edge_valid(Q)
            elapsed = time.process_time() - t0
            out[f"edge_collision_states_per_second_{representation}{label}"] = checker.fast_stats["states"] / elapsed
        for label, checker in (("", ws.collision), ("_coal", CollisionChecker(ws.robot, fast=False))):
            space.checker = checker
            for x, z in pairs[:10]:  # warm up
                space.edge_valid(x, z)
            space.reset()
            checker.reset_fast_stats()
            t0 = time.process_time()
            valid = [space.edge_valid(x, z) for x, z in pairs]
            elapsed = time.process_time() - t0
            states = checker.fast_stats["states"]
            out[f"edge_states_per_second_{representation}{label}"] = states / elapsed
            if not label:
                out[f"edge_microseconds_{representation}"] = 1e6 * elapsed / len(pairs)
                out[f"coal_fraction_{representation}"] = checker.fast_stats["coal"] / max(1, states)
                out[f"valid_edge_fraction_{representation}"] = sum(valid) / len(pairs)
                python_valid, python_states = np.array(valid), states
        space.checker = ws.collision
        planner = GRRTStar(space, PlannerSettings())
        X, Z = np.array([x for x, _ in pairs]), np.array([z for _, z in pairs])
        planner.edges_free(X[:10], Z[:10])  # warm up
        t0 = time.process_time()
        free, counts = planner.edges_free(X, Z)
        elapsed = time.process_time() - t0
        out[f"edge_states_per_second_{representation}_compiled"] = float(counts.sum()) / elapsed
        out[f"compiled_agreement_{representation}"] = float(np.mean(free == python_valid))
        out[f"compiled_state_count_ratio_{representation}"] = float(counts.sum()) / max(1, python_states)
    return out


def format_table(result: dict, targets: dict[str, float] | None = None) -> str:
    """Markdown table of `run`'s timings; plain numbers (rates, fractions) follow as a second table."""
    lines = ["| kernel | median (us) | target (us) |", "|---|---:|---:|"]
    rates = []
    for name, v in result.items():
        if not isinstance(v, dict):
            rates.append((name, v))
            continue
        t = (targets or {}).get(name)
        lines.append(f"| {name} | {v['median_us']:.2f} | {'' if t is None else t} |")
    if rates:
        lines += ["", "| figure | value |", "|---|---:|"]
        lines += [f"| {name} | {v:,.0f} |" if v > 10 else f"| {name} | {v:.3f} |" for name, v in rates]
    return "\n".join(lines)


TARGETS = {"phi": 15, "phi_dphi": 40, "explicit_distance_euclidean": 80, "explicit_distance_kinetic": 80,
           "implicit_distance_euclidean": 400, "implicit_distance_kinetic": 400, "valid": 100,
           "valid_batch_per_state": 60}
