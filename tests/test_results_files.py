"""The README's Results section states the figures of the committed JSON files in docs/results/: each figure the
README prints (Theorem 1, kernels, planning, browser, scaling) is parsed out of its bullet and compared with the
file's value rounded as the README prints it (same decimals, same significant figures, same exponent form)."""

from __future__ import annotations

import itertools
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from workbench.bench.planning import PEERS, zero_cells

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "docs" / "results"
NUMBER = r"(?:[0-9]{1,3}(?:,[0-9]{3})+|[0-9]+(?:\.[0-9]+)?(?:e[-+]?[0-9]+)?)"


def _readme_section(heading: str) -> str:
    """The README's raw text from `heading` up to the next `### ` heading."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    start = text.index(heading)
    return text[start:text.index("\n### ", start + 1)]


def _results_section() -> str:
    """The Results section before its first subsection, whitespace collapsed."""
    return re.sub(r"\s+", " ", _readme_section("## Results"))


def _bullet(name: str) -> str:
    """The README bullet `- **name** ...` up to the next bullet, whitespace collapsed."""
    section = _results_section()
    match = re.search(r"- \*\*" + re.escape(name) + r"\*\*(.*?)(?= - \*\*|$)", section)
    assert match, f"the README's Results section has no bullet **{name}**"
    return match.group(1)


def _load(name: str) -> dict:
    return json.loads((RESULTS / name).read_text(encoding="utf-8"))


def _lines(path: Path) -> list[dict]:
    """The records of a JSON-lines file (a sweep's results.jsonl), in file order."""
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines()]


def _summary(folder: Path) -> dict:
    """A sweep folder's summary.json."""
    return json.loads((folder / "summary.json").read_text(encoding="utf-8"))


def _by_key(folder: Path) -> dict[str, dict]:
    """A sweep folder's results.jsonl records by their "key" (problem, trial, budget)."""
    return {r["key"]: r for r in _lines(folder / "results.jsonl")}


def as_printed(value: float, printed: str) -> str:
    """`value` rounded the way `printed` is written: 4.5e-8 (mantissa decimals), 3.0e3, 154,000 (significant
    figures of a number with thousands separators), 9.5 (decimals), 52 (an integer)."""
    if "e" in printed:
        mantissa = printed.split("e")[0]
        decimals = len(mantissa.split(".")[1]) if "." in mantissa else 0
        m, e = f"{value:.{decimals}e}".split("e")
        return f"{m}e{int(e)}"
    if "," in printed:
        digits = printed.replace(",", "")
        figures = len(digits.rstrip("0")) or 1
        rounded = round(value, figures - len(str(int(value))))
        return f"{int(rounded):,}"
    decimals = len(printed.split(".")[1]) if "." in printed else 0
    return f"{value:.{decimals}f}"


def expect(text: str, pattern: str, *values: float) -> None:
    """`pattern` (NUMBER groups) matches in `text` and each group equals its value as printed."""
    match = re.search(pattern, text)
    assert match, f"the README no longer says {pattern!r} in: {text[:300]}..."
    printed = match.groups()
    assert len(printed) == len(values)
    for p, v in zip(printed, values, strict=True):
        assert p == as_printed(v, p), f"README states {p} where the file has {v!r} ({as_printed(v, p)} as printed)"


def test_as_printed_rounds_as_the_readme_prints():
    assert as_printed(4.4967e-8, "4.5e-8") == "4.5e-8"
    assert as_printed(2974.4, "3.0e3") == "3.0e3"
    assert as_printed(154406.4, "154,000") == "154,000"
    assert as_printed(15065.6, "15,000") == "15,000"
    assert as_printed(9.538, "9.5") == "9.5"
    assert as_printed(52.02, "52") == "52"
    assert as_printed(4.348, "4.4") == "4.3"


def test_theorem_1_figures_equal_equivalence_json():
    text, d = _bullet("Theorem 1"), _load("equivalence.json")
    assert "docs/results/equivalence.json" in text
    conv = {c["step"]: c for c in d["convergence"]}
    fine, mid, coarse = conv[0.0005], conv[0.001], conv[0.002]
    expect(text, rf"on ({NUMBER}) chart paths", len(d["paths"]))
    expect(text, rf"agree to ({NUMBER}) and ({NUMBER}) relative under both metrics at ({NUMBER}) rad",
           fine["joint"], fine["implicit"], fine["step"])
    expect(text, rf"\(({NUMBER}) \| ({NUMBER}) at ({NUMBER}) rad, ({NUMBER}) \| ({NUMBER}) at ({NUMBER}) rad\)",
           coarse["joint"], coarse["implicit"], coarse["step"], mid["joint"], mid["implicit"], mid["step"])
    expect(text, rf"falling ({NUMBER})× per halving", *[
        round(min(a[k] / b[k] for a, b in ((coarse, mid), (mid, fine)) for k in ("joint", "implicit")))])
    assert all(round(a[k] / b[k]) == 4 for a, b in ((coarse, mid), (mid, fine)) for k in ("joint", "implicit"))
    expect(text, rf"to ({NUMBER}) \| ({NUMBER}) after Richardson", d["max_relative_difference_extrapolated"]["joint"],
           d["max_relative_difference_extrapolated"]["implicit"])
    expect(text, rf"pullback metric ({NUMBER}) \(Euclidean\) and ({NUMBER}) \(kinetic-energy\)",
           d["eigenvalue_ratio"]["euclidean"], d["eigenvalue_ratio"]["kinetic"])
    assert d["max_relative_difference"] == max(fine["joint"], fine["implicit"])


def test_kernel_figures_equal_kernels_json():
    text, d = _bullet("Kernels"), _load("kernels.json")
    assert "docs/results/kernels.json" in text
    expect(text, rf"(?<!D)φ {NUMBER} → ({NUMBER}) µs", d["phi"]["median_us"])
    expect(text, rf"φ\+Dφ {NUMBER} → ({NUMBER}) µs", d["phi_dphi"]["median_us"])
    expect(text, rf"Newton projection {NUMBER} → ({NUMBER}) µs", d["project"]["median_us"])
    expect(text, rf"implicit midpoint distances {NUMBER}/{NUMBER} → ({NUMBER})/({NUMBER}) µs",
           d["implicit_distance_euclidean"]["median_us"], d["implicit_distance_kinetic"]["median_us"])
    expect(text, rf"validity {NUMBER} → ({NUMBER}) µs", d["valid"]["median_us"])
    expect(text, rf"collision alone ({NUMBER}) µs against coal's ({NUMBER}) µs", d["collision_free"]["median_us"],
           d["collision_free_coal"]["median_us"])
    expect(text, rf"({NUMBER}) states/s explicit and ({NUMBER}) implicit, against ({NUMBER}) and ({NUMBER}) with "
                 "coal alone", d["edge_states_per_second_explicit"], d["edge_states_per_second_implicit"],
           d["edge_states_per_second_explicit_coal"], d["edge_states_per_second_implicit_coal"])
    expect(text, rf"leaves ({NUMBER}) % \(explicit\) and ({NUMBER}) % \(implicit\)",
           100 * d["coal_fraction_explicit"], 100 * d["coal_fraction_implicit"])
    expect(text, rf"at its nodes\): ({NUMBER}) explicit and ({NUMBER}) implicit, the two checks agreeing on every edge",
           d["edge_states_per_second_explicit_compiled"], d["edge_states_per_second_implicit_compiled"])
    assert all(d[f"{k}_{rep}"] == 1.0 for k in ("compiled_agreement", "compiled_state_count_ratio")
               for rep in ("explicit", "implicit"))
    expect(text, rf"({NUMBER}) and ({NUMBER}) µs an edge", d["edge_microseconds_explicit"],
           d["edge_microseconds_implicit"])


def test_kernels_ab_at_7bf2342_equals_its_runs():
    """The Kernels bullet's interleaved runs of 7bf2342 against 295a664: kernels.json is 7bf2342's second run, and
    the sentence that begins "At 7bf2342 against 295a664" prints each side's fastest run (the highest rate), every
    run's edge checks agreeing with the compiled ones, and the range of 7bf2342's φ."""
    bullet, d = _bullet("Kernels"), _load("kernels_ab_7bf2342.json")
    runs = d["runs"]
    old, new = runs["295a664"], runs["7bf2342"]
    assert len(old) == len(new) == 4 and new[1] == _load("kernels.json")
    assert "the second of 7bf2342's four runs in `docs/results/kernels_ab_7bf2342.json`" in bullet
    text = bullet[bullet.index("At 7bf2342 against 295a664"):]

    def fastest(rs: list[dict], key: str) -> float:
        return min(r[key]["median_us"] for r in rs)

    def highest(rs: list[dict], key: str) -> float:
        return max(r[key] for r in rs)

    expect(text, rf"the projection ({NUMBER}) → ({NUMBER}) µs a call \(({NUMBER}) → ({NUMBER}) µs a state in batches",
           fastest(old, "project"), fastest(new, "project"), fastest(old, "project_batch32_per_state"),
           fastest(new, "project_batch32_per_state"))
    expect(text, rf"implicit midpoint distances ({NUMBER})/({NUMBER}) → ({NUMBER})/({NUMBER}) µs",
           *(fastest(rs, f"implicit_distance_{m}") for rs in (old, new) for m in ("euclidean", "kinetic")))
    expect(text, rf"compiled edge check ({NUMBER}) → ({NUMBER}) explicit and ({NUMBER}) → ({NUMBER}) implicit edge",
           *(highest(rs, f"edge_states_per_second_{rep}_compiled") for rep in ("explicit", "implicit")
             for rs in (old, new)))
    assert all(r[f"{k}_{rep}"] == 1.0 for r in old + new for k in ("compiled_agreement", "compiled_state_count_ratio")
               for rep in ("explicit", "implicit"))
    phi = [r["phi"]["median_us"] for r in new]
    was = [r["phi"]["median_us"] for r in old]
    expect(text, rf"Its runs gave φ ({NUMBER})–({NUMBER}) µs \(295a664's ({NUMBER})–({NUMBER}) µs\)",
           min(phi), max(phi), min(was), max(was))


def test_kernels_ab_at_dbee605_equals_its_runs():
    """The Kernels bullet's interleaved runs of dbee605 against 785752c: each side's fastest single projection, and
    dbee605's runs in the machine's fast spells (phi at most 2.2 us): their range and how many are within 5 us."""
    bullet, d = _bullet("Kernels"), _load("kernels_ab_dbee605.json")
    old, new = d["runs"]["785752c"], d["runs"]["dbee605"]
    assert len(old) == len(new) == 6
    text = bullet[bullet.index("At dbee605 `project`"):]
    expect(text, rf"\(`docs/results/kernels_ab_dbee605.json`\), ({NUMBER}) → ({NUMBER}) µs the fastest run of each "
                 r"side",
           min(r["project"]["median_us"] for r in old), min(r["project"]["median_us"] for r in new))
    fast = [r["project"]["median_us"] for r in new if r["phi"]["median_us"] <= 2.2]
    expect(text, rf"the ({NUMBER}) of dbee605's ({NUMBER}) runs in the machine's fast spells \(φ at most ({NUMBER}) "
                 rf"µs\) gave ({NUMBER})–({NUMBER}) µs, within the ({NUMBER}) µs target in ({NUMBER}) of the "
                 rf"({NUMBER})",
           len(fast), len(new), 2.2, min(fast), max(fast), 5, sum(x <= 5.0 for x in fast), len(fast))


def _range(cells: list[dict], key: str) -> tuple[float, float]:
    values = [c[key] for c in cells]
    return min(values), max(values)


def test_planning_figures_equal_the_planning_json():
    text = _bullet("Planning")
    match = re.search(r"--json docs/results/(\S+\.json)", text)
    assert match, "the Planning bullet names no JSON file"
    d = _load(match.group(1))
    res = d["results"]
    expect(text, rf"--trials ({NUMBER}) --budget ({NUMBER})", d["trials"], d["budget"])
    expect(text, rf"({NUMBER}) trials × ({NUMBER}) s on each problem", d["trials"], d["budget"])
    if "every run solved" in text:
        assert all(r["success"] for r in d["records"]), [r for r in d["records"] if not r["success"]]
    first = {v: _range(list(res[v].values()), "median_first_solution_s") for v in res}
    expect(text, rf"median first solution ({NUMBER})–({NUMBER}) s \(explicit Euclidean\), ({NUMBER})–({NUMBER}) s "
                 rf"\(explicit kinetic-energy\), ({NUMBER})–({NUMBER}) s \(implicit Euclidean\), ({NUMBER})–({NUMBER})"
                 r" s \(implicit kinetic-energy\)",
           *first["explicit-euclidean"], *first["explicit-kinetic"], *first["implicit-euclidean"],
           *first["implicit-kinetic"])
    implicit = list(res["implicit-euclidean"].values()) + list(res["implicit-kinetic"].values())
    expect(text, rf"\(`median_postprocess_s`\): ({NUMBER})–({NUMBER}) s explicit Euclidean, ({NUMBER})–({NUMBER}) s "
                 "implicit", *_range(list(res["explicit-euclidean"].values()), "median_postprocess_s"),
           *_range(implicit, "median_postprocess_s"))
    prop = d["table_ii_property"]
    expect(text, rf"the Table II property holds on ({NUMBER}) of ({NUMBER}) problems",
           sum(v is True for v in prop.values()), len(prop))
    match = re.search(rf"On (.+?) the implicit Euclidean planner reaches the explicit planner's class \(within 5 % of "
                      rf"its median length\) in ({NUMBER}) of ({NUMBER}) trials", text)
    assert match, "the Planning bullet no longer counts the implicit planner's trials in the explicit planner's class"
    problems = [p.replace("→", "->") for p in re.split(r", | and ", match.group(1))]
    assert problems and all(p in res["implicit-euclidean"] for p in problems), problems
    trials = [r for r in d["records"] if r["variant"] == "implicit-euclidean" and r["problem"] in problems]
    reached = sum(r["length_euclidean"] <= 1.05 * res["explicit-euclidean"][r["problem"]]["median_length_euclidean"]
                  for r in trials)
    assert (int(match.group(2)), int(match.group(3))) == (reached, len(trials))


def test_browser_figures_equal_browser_measure_json():
    text, d = _bullet("Browser workbench"), _load("browser_measure.json")
    assert "docs/results/browser_measure.json" in text
    expect(text, rf"--budget ({NUMBER}) --json docs/results/browser_measure.json", d["budget_s"])
    assert "M→T explicit Euclidean" in text and d["problem"] == "M->T explicit/euclidean"
    expect(text, rf"seed ({NUMBER})", d["seed"])
    assert ("low graphics" in text) == bool(d["low_graphics"])
    expect(text, rf"load average ({NUMBER})\)", d["load_average_1min"])
    expect(text, rf"page ready in ({NUMBER}) s", d["page_ready_s"])
    assert ("taken on the page's own clock" in text) == (d.get("timing") == "page clock")
    expect(text, rf"on screen in ({NUMBER}) s", d["first_path_s"])
    expect(text, rf"retimed motion arrives in ({NUMBER}) s", d["final_motion_s"])
    expect(text, rf"round trip while planning ({NUMBER}) ms median", d["round_trip_ms_median"])
    expect(text, rf"draws ({NUMBER}) frames per second when idle but only ({NUMBER}) while", d["idle_fps"],
           d["playback_fps"])
    assert d["server_tracebacks"] == 0


def _browser_runs(commit: str) -> list[dict]:
    """The four runs of `commit` alone in docs/results/browser_measure_ab_b8f55aa.json, in order; none logged a server
    traceback."""
    runs = [r for k, r in _load("browser_measure_ab_b8f55aa.json")["runs"].items() if k.startswith(f"{commit}-alone-")]
    assert len(runs) == 4 and all(r["server_tracebacks"] == 0 for r in runs)
    return runs

def test_browser_runs_at_94d9ef6_equal_their_file():
    """The Browser bullet's four runs at 94d9ef6: their final-motion times in order, their load averages and by how
    much each missed budget + 1 s, as docs/results/browser_measure_ab_b8f55aa.json holds them."""
    text, runs = _bullet("Browser workbench"), _browser_runs("94d9ef6")
    loads = [r["load_average_1min"] for r in runs]
    late = [r["final_motion_s"] - r["budget_s"] - 1.0 for r in runs]
    assert min(late) > 0
    expect(text, rf"At 94d9ef6 \(dedbedf's code, after its protocol; load average ({NUMBER})–({NUMBER})\) four "
                 rf"runs gave ({NUMBER}), ({NUMBER}), ({NUMBER}) and ({NUMBER}) s: the target missed in all four, by "
                 rf"({NUMBER})–({NUMBER}) s", min(loads), max(loads), *(r["final_motion_s"] for r in runs), min(late),
           max(late))


def test_browser_runs_at_dbee605_equal_their_file():
    """The Browser bullet's four runs at dbee605: their final-motion times in order, their load averages, how long
    after the budget the two within budget + 1 s arrived and by how much the other two missed it."""
    text, runs = _bullet("Browser workbench"), _browser_runs("dbee605")
    loads = [r["load_average_1min"] for r in runs]
    after = [r["final_motion_s"] - r["budget_s"] for r in runs]
    assert [a <= 1.0 for a in after] == [True, True, False, False]
    expect(text, rf"At dbee605 \(from a clean clone of it; load average ({NUMBER})–({NUMBER})\) four runs gave "
                 rf"({NUMBER}), ({NUMBER}), ({NUMBER}) and ({NUMBER}) s: within the target in the first two, "
                 rf"({NUMBER}) and ({NUMBER}) s after the budget, and missed by ({NUMBER}) and ({NUMBER}) s in the "
                 r"others",
           min(loads), max(loads), *(r["final_motion_s"] for r in runs), after[0], after[1], after[2] - 1.0,
           after[3] - 1.0)


def test_scaling_figures_equal_scaling_json():
    text, d = _bullet("Scaling"), _load("scaling.json")
    assert "docs/results/scaling.json" in text
    expect(text, rf"\(({NUMBER}) paper trials, planner capped at ({NUMBER}) iterations", d["tasks"],
           d["max_iterations"])
    w = d["wall_s"]
    expect(text, rf"takes ({NUMBER}) s with 1 worker and ({NUMBER}) s with 2 on the local pool \(speedup ({NUMBER})\)"
                 rf", ({NUMBER}) s and ({NUMBER}) s on Ray \(({NUMBER});", w["local"]["1"], w["local"]["2"],
           d["speedup"]["local"], w["ray"]["1"], w["ray"]["2"], d["speedup"]["ray"])
    if "identical across" in text:
        assert d["identical_results"] is True


@pytest.mark.parametrize("name", ["equivalence.json", "kernels.json", "browser_measure.json", "scaling.json"])
def test_result_files_hold_finite_numbers(name):
    def walk(x):
        if isinstance(x, dict):
            for v in x.values():
                walk(v)
        elif isinstance(x, list):
            for v in x:
                walk(v)
        elif isinstance(x, float):
            assert math.isfinite(x)

    walk(_load(name))


def test_first_solution_figures_equal_first_solutions_json():
    text, d = _bullet("First solutions"), _load("first_solutions.json")
    assert "docs/results/first_solutions.json" in text and f"× {d['seeds']} seeds" in text
    e, i = d["explicit"], d["implicit"]
    expect(text, rf"explicit ({NUMBER}) s median \(p95 ({NUMBER})\) with the compiled greedy phase against "
                 rf"({NUMBER}) s \(p95 ({NUMBER})\)", e["compiled"]["median_cpu_s"], e["compiled"]["p95_cpu_s"],
           e["python"]["median_cpu_s"], e["python"]["p95_cpu_s"])
    expect(text, rf"\(({NUMBER}) against ({NUMBER}) median\)", e["compiled"]["median_iterations"],
           e["python"]["median_iterations"])
    expect(text, rf"implicit ({NUMBER}) s \(p95 ({NUMBER})\) against ({NUMBER}) s \(p95 ({NUMBER})\), "
                 rf"({NUMBER}) against ({NUMBER}) iterations", i["compiled"]["median_cpu_s"],
           i["compiled"]["p95_cpu_s"], i["python"]["median_cpu_s"], i["python"]["p95_cpu_s"],
           i["compiled"]["median_iterations"], i["python"]["median_iterations"])
    runs = sum(r[m]["solved"] for r in (e, i) for m in ("compiled", "python"))
    expect(text, rf"All ({NUMBER}) runs solved", runs)
    ec, ic = e["compiled"], i["compiled"]
    expect(text, rf"the largest 95th percentile is ({NUMBER}) × its median in CPU seconds and ({NUMBER}) × in "
                 rf"iterations \(explicit\), ({NUMBER}) × and ({NUMBER}) × \(implicit\)", ec["max_p95_ratio_cpu"],
           ec["max_p95_ratio_iterations"], ic["max_p95_ratio_cpu"], ic["max_p95_ratio_iterations"])
    short = [ec["per_problem"][p] for p in ("M->T", "T->M")]
    expect(text, rf"connects in a median of ({NUMBER})–({NUMBER}) iterations and at the 95th percentile in "
                 rf"({NUMBER})–({NUMBER})", *sorted(c["median_iterations"] for c in short),
           *sorted(c["p95_iterations"] for c in short))

    def within(r: dict) -> int:
        return sum(c["p95_cpu_s"] <= 4 * c["median_cpu_s"] for c in r["per_problem"].values())

    assert within(ic) == len(ic["per_problem"]) and "on every problem for the implicit planner" in text
    expect(text, rf"and on ({NUMBER}) of 6 for the explicit one \(T→M: ({NUMBER}) s median, ({NUMBER}) s p95\)",
           within(ec), ec["per_problem"]["T->M"]["median_cpu_s"], ec["per_problem"]["T->M"]["p95_cpu_s"])
    assert runs == sum(r[m]["cases"] for r in (e, i) for m in ("compiled", "python"))


def test_first_solutions_ab_at_ca230ba_equals_its_runs():
    """The First solutions bullet's interleaved bench runs of ca230ba and 8e15b21: the explicit compiled medians'
    ranges per commit, and the same iteration counts (the reach test admits the same draws)."""
    text, d = _bullet("First solutions"), _load("first_solutions_ab_ca230ba.json")
    runs = {c: [r for r in d["runs"].values() if r["commit"] == c] for c in ("8e15b21", "ca230ba")}
    assert [len(r) for r in runs.values()] == [3, 3]
    medians = {c: [r["explicit"]["compiled"]["median_cpu_s"] for r in rs] for c, rs in runs.items()}
    expect(text, rf"8e15b21 ({NUMBER})–({NUMBER}) s explicit, ca230ba ({NUMBER})–({NUMBER}) s",
           min(medians["8e15b21"]), max(medians["8e15b21"]), min(medians["ca230ba"]), max(medians["ca230ba"]))
    counts = {json.dumps({rep: {m: [r[rep][m]["per_problem"][p]["median_iterations"] for p in sorted(
        r[rep][m]["per_problem"])] for m in ("compiled", "python")} for rep in ("explicit", "implicit")})
        for rs in runs.values() for r in rs}
    assert len(counts) == 1 and "the same iteration counts" in text
    assert all(r[rep][m]["solved"] == r[rep][m]["cases"] for rs in runs.values() for r in rs
               for rep in ("explicit", "implicit") for m in ("compiled", "python"))


def test_peer_figures_equal_the_peer_runs_and_their_evidence():
    text = _bullet("OMPL peers")
    match = re.search(r"--planners-from docs/results/(\S+) .*?--json docs/results/(\S+\.json)`", text)
    assert match, "the OMPL peers bullet names no peer run"
    sweep, planning = match.group(1), _load(match.group(2))
    assert match.group(2).startswith(sweep + "/")
    expect(text, rf"--trials ({NUMBER}) --budget ({NUMBER})", planning["trials"], planning["budget"])
    res = planning["results"]
    for space, where in (("chart", "on the chart's parameters"), ("projected", "on ProjectedStateSpace")):
        cells = [list(res[f"ompl-{space}-{p}"].values()) for p in PEERS]
        solved = [sum(c["successes"] for c in per) for per in cells]
        runs = {sum(c["trials"] for c in per) for per in cells}
        assert len(runs) == 1, runs
        expect(text, rf"{where} RRTConnect solved ({NUMBER}), RRT\* ({NUMBER}), InformedRRT\* ({NUMBER}) and "
                     rf"BIT\* ({NUMBER}) of ({NUMBER}) runs", *solved, runs.pop())
    ratios = planning["peer_ratios"]
    for variant, label in (("explicit-euclidean", "explicit"), ("implicit-euclidean", "implicit")):
        t = [ratios[p][variant]["first_solution"] for p in ratios]
        length = [ratios[p][variant]["length_euclidean"] for p in ratios]
        expect(text, rf"{label} Euclidean planner: time ratio ({NUMBER})–({NUMBER}), length ratio "
                     rf"({NUMBER})–({NUMBER})", min(t), max(t), min(length), max(length))
    match = re.search(r"peers-evidence --from docs/results/(\S+\.json) .*?--json docs/results/(\S+\.json)`", text)
    assert match, "the OMPL peers bullet names no evidence run"
    assert match.group(1) == f"{sweep}/bench_planning.json", "the evidence is not of the peer run the bullet names"
    ev = _load(match.group(2))
    assert ev["cells"] == zero_cells(planning)  # the evidence covers exactly the run's zero-scoring cells
    without = [c for per in ev["without_shelf"].values() for c in per.values()]
    expect(text, rf"with the shelf removed they solve ({NUMBER}) of ({NUMBER}) runs",
           sum(c["successes"] for c in without), sum(c["trials"] for c in without))
    s = ev["samplers"]["projected"]
    expect(text, rf"OMPL's projection converges from ({NUMBER}) of ({NUMBER}) of its own samples, but only "
                 rf"({NUMBER}) % of the projections land inside the joint limits and ({NUMBER}) % are also "
                 "collision-free", s["converged"] * s["samples"], s["samples"], 100 * s["converged_in_bounds"],
           100 * s["converged_valid"])


def _protocol_section() -> tuple[str, Path]:
    """The README's protocol subsection (raw text) and the sweep folder its `bench paper --out` command names."""
    section = _readme_section("### The paper protocol")
    match = re.search(r"workbench bench paper --trials [0-9]+ --budget [0-9.]+ --workers [0-9]+ --out "
                      r"docs/results/(\S+?)`", section)
    assert match, "the protocol section names no `workbench bench paper` run"
    return section, RESULTS / match.group(1)


def test_protocol_tables_equal_the_sweep_tables():
    """Every table row the protocol section prints is a row of the named sweep's tables.md, and the section prints
    every row of its Table II and of the property per block."""
    section, sweep = _protocol_section()
    tables = (sweep / "tables.md").read_text(encoding="utf-8").splitlines()
    printed = [line for line in section.splitlines() if line.startswith("|")]
    for line in printed:
        assert line in tables, f"the README's protocol row {line!r} is not in {sweep.name}/tables.md"
    wanted = [line for line in tables if line.startswith(("| planner:", "| smoothed:"))]
    assert wanted and all(line in printed for line in wanted)


def test_protocol_figures_equal_the_sweep_summary():
    """The protocol section's Table I sums, their agreement and the first-solution ranges equal summary.json."""
    section, sweep = _protocol_section()
    text = re.sub(r"\s+", " ", section)
    d = _summary(sweep)
    t1 = d["table_i"]
    expect(text, rf"flat ({NUMBER}) \(Euclidean measure\) and ({NUMBER}) \(kinetic-energy measure\), Euclidean "
                 rf"({NUMBER}) and ({NUMBER}), kinetic-energy ({NUMBER}) and ({NUMBER}), the three measures agreeing "
                 rf"to ({NUMBER}) relative",
           *(t1[m][f"{k}_explicit"] for m in ("flat", "euclidean", "kinetic") for k in ("euclidean", "kinetic")),
           max(d["table_i_agreement"].values()))
    planning = d["planning"]
    runs = len(planning) * d["trials"]
    if "Every planner solved every trial" in text:
        assert all(c["success_rate"] == 1.0 for per in planning.values() for c in per.values())
        expect(text, rf"\(({NUMBER}) of ({NUMBER})\)", runs, runs)

    def first(rep: str) -> tuple[float, float]:
        values = [c["median_first_solution_s"] for v, per in planning.items() if v.startswith(rep)
                  for c in per.values()]
        return min(values), max(values)

    expect(text, rf"median first solutions of ({NUMBER})–({NUMBER}) s \(explicit\) and ({NUMBER})–({NUMBER}) s "
                 r"\(implicit\)", *first("explicit"), *first("implicit"))


def test_postprocess_figures_equal_postprocess_json():
    text, d = _bullet("Post-processing"), _load("postprocess.json")
    after = d["after"]
    match = re.search(r"At ([0-9a-f]{7,}) \(`after`, load average (" + NUMBER + ")–(" + NUMBER + ")", text)
    assert match, "the Post-processing bullet names no commit for its `after` run"
    assert match.group(1) == after["commit"], (match.group(1), after["commit"])
    expect(text, rf"load average ({NUMBER})–({NUMBER});", after["load_average_before"][0],
           after["load_average_after"][0])
    kinetic = [r for r in after["records"] if r["metric"] == "kinetic"]
    assert len(kinetic) == 1
    expect(text, rf"\) ({NUMBER}) s explicit, ({NUMBER}) s implicit, ({NUMBER}) s kinetic,",
           after["median_postprocess_s_explicit"], after["median_postprocess_s_implicit"], kinetic[0]["postprocess_s"])
    counts = [r["candidates"] for r in after["records"]]
    expect(text, rf"so ({NUMBER})–({NUMBER}) runs solve", min(counts), max(counts))
    verify = [r["cpu_s"]["verify_path"] for r in after["records"]]
    lengths = [r["cpu_s"]["induced_lengths"] for r in after["records"]]
    expect(text, rf"Verification is ({NUMBER})–({NUMBER}) s of it, lengths ≤ ({NUMBER}) s", min(verify), max(verify),
           max(lengths))
    assert all(r["success"] for r in after["records"])


def _implicit_within(summary: dict, block: str, metric: str, measure: str, tolerance: float = 0.05) -> int:
    """Problems on which the implicit row of `metric` is within `tolerance` (relative) of the explicit row under
    `measure`."""
    sep = "-" if block == "planner" else ":"
    rows = summary["table_ii"]
    im, ex = rows[f"{block}:implicit{sep}{metric}"], rows[f"{block}:explicit{sep}{metric}"]
    return sum(im[p][measure] is not None and ex[p][measure] is not None
               and abs(im[p][measure] - ex[p][measure]) <= tolerance * ex[p][measure] for p in ex)


SWEEP_SECTIONS = ("### The implicit planner with chart informed draws", "### The 20 × 10 s protocol at 9b82bd1",
                  "### The 20 × 10 s protocol at 5a347d5", "### The 20 × 10 s protocol at ee763fb",
                  "### The 20 × 10 s protocol at dedbedf")


@pytest.mark.parametrize("heading", SWEEP_SECTIONS)
def test_sweep_section_equals_its_files(heading):
    """A 20-trial section's tables are rows of its sweep's tables.md (all of Table II and the property printed),
    and its counts (implicit rows within 5 %, own-metric ordering per block, first-solution ranges) equal its sweep's
    and the earlier sweep's (the second `bench paper` command it names) summary.json."""
    section = _readme_section(heading)
    runs = re.findall(r"workbench bench paper --trials [0-9]+ --budget [0-9.]+ --workers [0-9]+ --out "
                      r"docs/results/(\S+?)`", re.sub(r"\s+", " ", section))
    assert len(runs) == 2
    new, old = (RESULTS / r for r in runs)
    tables = (new / "tables.md").read_text(encoding="utf-8").splitlines()
    printed = [line for line in section.splitlines() if line.startswith("|")]
    assert all(line in tables for line in printed)
    assert all(line in printed for line in tables if line.startswith(("| planner:", "| smoothed:")))
    s_new, s_old = (_summary(f) for f in (new, old))
    text = re.sub(r"\s+", " ", section)
    counts = []
    for block in ("planner", "smoothed"):
        for metric in ("euclidean", "kinetic"):
            counts += [_implicit_within(s, block, metric, m) for s in (s_new, s_old) for m in ("euclidean", "kinetic")]
    expect(text, rf"Euclidean row ({NUMBER}) and ({NUMBER}) \(Euclidean and kinetic-energy measure; was ({NUMBER}) "
                 rf"and ({NUMBER})\), kinetic-energy row ({NUMBER}) and ({NUMBER}) \(was ({NUMBER}) and ({NUMBER})\); "
                 rf"smoothed, Euclidean row ({NUMBER}) and ({NUMBER}) \(was ({NUMBER}) and ({NUMBER})\), "
                 rf"kinetic-energy row ({NUMBER}) and ({NUMBER}) \(was ({NUMBER}) and ({NUMBER})\)", *counts)
    blocks = ("planner:implicit", "planner:explicit", "smoothed:explicit", "smoothed:implicit")
    own = [sum(bool(c["own"]) for c in s["table_ii_checks"][b].values()) for s in (s_new, s_old) for b in blocks]
    expect(text, rf"on ({NUMBER}), ({NUMBER}), ({NUMBER}) and ({NUMBER}) of 6 problems \(was ({NUMBER}), "
                 rf"({NUMBER}), ({NUMBER}) and ({NUMBER})\)", *own)

    def first(s: dict, rep: str) -> list[float]:
        values = [c["median_first_solution_s"] for v, per in s["planning"].items() if v.startswith(rep)
                  for c in per.values()]
        return [min(values), max(values)]

    expect(text, rf"median first solutions of ({NUMBER})–({NUMBER}) s \(explicit\) and ({NUMBER})–({NUMBER}) s "
                 rf"\(implicit\), against ({NUMBER})–({NUMBER}) s and ({NUMBER})–({NUMBER}) s",
           *first(s_new, "explicit"), *first(s_new, "implicit"), *first(s_old, "explicit"), *first(s_old, "implicit"))


def _expect_smoother_agreement(section: str, folder) -> None:
    """The section's count of smoothed rows within 1 % (the smoother from either planner's motion)."""
    summary = _summary(folder)
    expect(section, rf"within 1 %\) on ({NUMBER}) and ({NUMBER}) problems under the Euclidean objective and "
                    rf"({NUMBER}) and ({NUMBER}) under the kinetic-energy one",
           *(_implicit_within(summary, "smoothed", metric, m, 0.01) for metric in ("euclidean", "kinetic")
             for m in ("euclidean", "kinetic")))


def test_protocol_at_5a347d5_states_its_optima_post_processing_and_percentiles():
    """The 5a347d5 section: the smoother's agreement, the explicit kinetic-energy planner's trials below 1.60 on
    B->M and M->B (this sweep's and 9b82bd1's), the post-processing medians per variant, and the first solutions'
    95th percentiles (their range per representation, the largest ratio to the median)."""
    section = re.sub(r"\s+", " ", _readme_section("### The 20 × 10 s protocol at 5a347d5"))
    new, old = (RESULTS / r for r in re.findall(r"--out docs/results/(\S+?)`", section))
    _expect_smoother_agreement(section, new)
    records = {f: _lines(f / "results.jsonl") for f in (new, old)}

    def below(folder, problem: str) -> int:
        return sum(r["planners"]["explicit-kinetic"]["length_kinetic"] < 1.60 for r in records[folder]
                   if r["problem"] == problem)

    expect(section, rf"on B→M in ({NUMBER}) of 20 trials \(was ({NUMBER})\) and on M→B in ({NUMBER}) of 20 \(was "
                    rf"({NUMBER})\)", below(new, "B->M"), below(old, "B->M"), below(new, "M->B"), below(old, "M->B"))

    def pp(folder, variant: str) -> float:
        return float(np.median([r["planners"][variant]["postprocess_s"] for r in records[folder]]))

    expect(section, rf"({NUMBER}) s explicit Euclidean, ({NUMBER}) s explicit flat, ({NUMBER}) s explicit "
                    rf"kinetic-energy \(was ({NUMBER}) s\), ({NUMBER}) s implicit Euclidean and ({NUMBER}) s implicit "
                    rf"kinetic-energy \(was ({NUMBER}) s\)",
           pp(new, "explicit-euclidean"), pp(new, "explicit-flat"), pp(new, "explicit-kinetic"),
           pp(old, "explicit-kinetic"), pp(new, "implicit-euclidean"), pp(new, "implicit-kinetic"),
           pp(old, "implicit-kinetic"))
    planning = _summary(new)["planning"]
    p95 = {rep: [c["p95_first_solution_s"] for v, per in planning.items() if v.startswith(rep)
                 for c in per.values()] for rep in ("explicit", "implicit")}
    ratio = {v: max(c["p95_first_solution_s"] / c["median_first_solution_s"] for c in per.values())
             for v, per in planning.items()}
    expect(section, rf"is ({NUMBER})–({NUMBER}) s explicit and ({NUMBER})–({NUMBER}) s implicit, at most ({NUMBER}) × "
                    rf"its median for a Euclidean or kinetic-energy planner .* and ({NUMBER}) × for the flat one",
           min(p95["explicit"]), max(p95["explicit"]), min(p95["implicit"]), max(p95["implicit"]),
           max(r for v, r in ratio.items() if v != "explicit-flat"), ratio["explicit-flat"])


VARIANT_NAMES = {"explicit Euclidean": "explicit-euclidean", "explicit kinetic-energy": "explicit-kinetic",
                 "explicit flat": "explicit-flat", "implicit Euclidean": "implicit-euclidean",
                 "implicit kinetic-energy": "implicit-kinetic"}


@pytest.mark.parametrize("heading", ["### The 20 × 10 s protocol at ee763fb", "### The 20 × 10 s protocol at dedbedf"])
def test_protocol_states_its_first_solutions_post_processing_and_percentiles(heading):
    """A protocol section against the earlier sweep it names: first solutions of the same cost and their time ratio,
    the post-processing medians per variant and their change, the first solutions' 95th percentiles (the cell of the
    largest ratio to the median is the one the section names), the smoother's agreement and the explicit
    kinetic-energy planner's trials below 1.60 on B->M and M->B."""
    section = re.sub(r"\s+", " ", _readme_section(heading))
    new, old = (RESULTS / r for r in re.findall(r"--out docs/results/(\S+?)`", section))
    previous = old.name.rsplit("-", 1)[1]
    _expect_smoother_agreement(section, new)
    records = {f: _by_key(f) for f in (new, old)}
    assert records[new].keys() == records[old].keys()
    same, ratios = 0, []
    for key, r in records[new].items():
        for variant, run in r["planners"].items():
            was = records[old][key]["planners"][variant]
            if run["history"] and was["history"] and run["history"][0][1] == pytest.approx(was["history"][0][1],
                                                                                          rel=1e-9):
                same += 1
                ratios.append(run["first_solution_s"] / was["first_solution_s"])
    total = sum(len(r["planners"]) for r in records[new].values())
    expect(section, rf"({NUMBER}) of the ({NUMBER}) first solutions have the same cost as at {previous} .*? found a "
                    rf"median ({NUMBER}) × (?:later|as late)", same, total, float(np.median(ratios)))

    def below(folder, problem: str) -> int:
        return sum(r["planners"]["explicit-kinetic"]["length_kinetic"] < 1.60 for r in records[folder].values()
                   if r["problem"] == problem)

    expect(section, rf"on B→M in ({NUMBER}) of 20 trials \(was ({NUMBER})\) and on M→B in ({NUMBER}) of 20 \(was "
                    rf"({NUMBER})\)", below(new, "B->M"), below(old, "B->M"), below(new, "M->B"), below(old, "M->B"))
    variants = ("explicit-euclidean", "explicit-flat", "explicit-kinetic", "implicit-euclidean", "implicit-kinetic")
    pp = {f: [float(np.median([r["planners"][v]["postprocess_s"] for r in records[f].values()])) for v in variants]
          for f in (new, old)}
    change = [100 * (1 - a / b) for a, b in zip(pp[new], pp[old], strict=True)]
    expect(section, rf"({NUMBER}) s explicit Euclidean \(was ({NUMBER}) s\), ({NUMBER}) s explicit flat \(was "
                    rf"({NUMBER}) s\), ({NUMBER}) s explicit kinetic-energy \(was ({NUMBER}) s\), ({NUMBER}) s "
                    rf"implicit Euclidean \(was ({NUMBER}) s\) and ({NUMBER}) s implicit kinetic-energy \(was "
                    rf"({NUMBER}) s\): "
                    rf"({NUMBER})–({NUMBER}) % less", *(x for pair in zip(pp[new], pp[old], strict=True) for x in pair),
           min(change), max(change))
    planning = {f: _summary(f)["planning"] for f in (new, old)}
    p95 = {rep: [c["p95_first_solution_s"] for v, per in planning[new].items() if v.startswith(rep)
                 for c in per.values()] for rep in ("explicit", "implicit")}
    ratio = {f: {(v, p): c["p95_first_solution_s"] / c["median_first_solution_s"] for v, per in planning[f].items()
                 for p, c in per.items()} for f in (new, old)}
    worst = max((k for k in ratio[new] if k[0] != "explicit-flat"), key=ratio[new].get)
    named = re.search(r"Euclidean or kinetic-energy planner \((\w+ [\w-]+) ([BMT])→([BMT]):", section)
    assert named and (VARIANT_NAMES[named.group(1)], f"{named.group(2)}->{named.group(3)}") == worst, worst
    expect(section, rf"is ({NUMBER})–({NUMBER}) s explicit and ({NUMBER})–({NUMBER}) s implicit, at most ({NUMBER}) × "
                    rf"its median for a Euclidean or kinetic-energy planner \([\w -]+ [BMT]→[BMT]: ({NUMBER}) s "
                    rf"median, ({NUMBER}) s p95; was ({NUMBER}) ×\) and ({NUMBER}) × for the flat one \(was ({NUMBER}) "
                    rf"×\); within 4 × in ({NUMBER}) of the ({NUMBER}) planner and problem cells",
           min(p95["explicit"]), max(p95["explicit"]), min(p95["implicit"]), max(p95["implicit"]),
           ratio[new][worst], planning[new][worst[0]][worst[1]]["median_first_solution_s"],
           planning[new][worst[0]][worst[1]]["p95_first_solution_s"],
           max(r for k, r in ratio[old].items() if k[0] != "explicit-flat"),
           max(r for k, r in ratio[new].items() if k[0] == "explicit-flat"),
           max(r for k, r in ratio[old].items() if k[0] == "explicit-flat"),
           sum(r <= 4 for r in ratio[new].values()), len(ratio[new]))


def _split_half_spread(lengths: np.ndarray) -> tuple[int, float]:
    """Over every split of the trials' lengths (20,) into two halves of 10 (each split once: trial 0 in the first
    half), the number of splits and the median relative difference of the halves' medians."""
    n = len(lengths)
    first = np.array([c for c in itertools.combinations(range(n), n // 2) if c[0] == 0])
    chosen = np.zeros((len(first), n), dtype=bool)
    chosen[np.arange(len(first))[:, None], first] = True
    tiled = np.broadcast_to(lengths, chosen.shape)
    a = np.median(tiled[chosen].reshape(len(first), -1), axis=1)
    b = np.median(tiled[~chosen].reshape(len(first), -1), axis=1)
    return len(first), float(np.median(np.abs(a - b) / np.minimum(a, b)))


def test_protocol_at_dedbedf_states_the_kinetic_rows_split_half_spread():
    """The dedbedf section's kinetic-energy rows under the Euclidean measure (explicit against implicit on B->T,
    M->T and T->B) and the spread of one planner's own trials: the median relative difference of the halves' medians
    over every split into two halves of 10."""
    section = re.sub(r"\s+", " ", _readme_section("### The 20 × 10 s protocol at dedbedf"))
    folder = RESULTS / re.search(r"--out docs/results/(\S+?)`", section).group(1)
    summary = _summary(folder)["table_ii"]
    rows = [summary[f"planner:{rep}-kinetic"][p]["euclidean"] for rep in ("explicit", "implicit")
            for p in ("B->T", "M->T", "T->B")]
    expect(section, rf"\(B→T, M→T and T→B: explicit ({NUMBER}), ({NUMBER}) and ({NUMBER}) against implicit "
                    rf"({NUMBER}), ({NUMBER}) and ({NUMBER})\)", *rows)
    records = _lines(folder / "results.jsonl")

    def spread(variant: str, problem: str) -> tuple[int, float]:
        lengths = [r["planners"][variant]["length_euclidean"] for r in sorted(records, key=lambda r: r["trial"])
                   if r["problem"] == problem]
        return _split_half_spread(np.array(lengths))

    (splits, bt), (_, tb) = spread("explicit-kinetic", "B->T"), spread("implicit-kinetic", "T->B")
    (_, mt_explicit), (_, mt_implicit) = spread("explicit-kinetic", "M->T"), spread("implicit-kinetic", "M->T")
    expect(section, rf"\(({NUMBER}) splits\), the halves' medians are a median ({NUMBER}) % apart for the explicit "
                    rf"planner on B→T and ({NUMBER}) % for the implicit one on T→B", splits, 100 * bt, 100 * tb)
    expect(section, rf"the gap \(({NUMBER}) % explicit, ({NUMBER}) % implicit\)", 100 * mt_explicit, 100 * mt_implicit)
    assert min(bt, tb) > 0.05 > max(mt_explicit, mt_implicit)


def test_protocol_at_9b82bd1_states_its_smoother_agreement_and_its_reruns():
    """The 9b82bd1 section's smoothed rows within 1 % (the smoother from either planner's motion), the two cold-cache
    records it set aside (their planning time over the budget) and the rerun's largest overrun."""
    section = re.sub(r"\s+", " ", _readme_section("### The 20 × 10 s protocol at 9b82bd1"))
    folder = RESULTS / re.search(r"--out docs/results/(\S+?)`", section).group(1)
    _expect_smoother_agreement(section, folder)
    cold = _lines(folder / "cold-cache.jsonl")
    assert len(cold) == 2 and all(r["planners"]["implicit-euclidean"]["planning_s"] > 11 for r in cold)
    records = _lines(folder / "results.jsonl")
    assert {r["key"] for r in cold} <= {r["key"] for r in records} and len(records) == 120
    assert max(p["planning_s"] for r in records for p in r["planners"].values()) < 10.02


def test_chart_informed_sweep_first_solutions_equal_the_records():
    """The section's first-solution comparison: how many of the planner runs' first solutions have the same cost in
    both sweeps (the greedy phase is unchanged), and the median per-run ratio of their times."""
    section = re.sub(r"\s+", " ", _readme_section("### The implicit planner with chart informed draws"))
    a, b = (_by_key(RESULTS / r) for r in re.findall(r"--out docs/results/(\S+?)`", section))
    runs = [(a[k]["planners"][v], b[k]["planners"][v]) for k in a for v in a[k]["planners"]]
    same = sum(x["history"][0][1] == y["history"][0][1] for x, y in runs)
    ratio = float(sorted(y["first_solution_s"] / x["first_solution_s"] for x, y in runs)[len(runs) // 2])
    expect(section, rf"({NUMBER}) of the ({NUMBER}) first solutions have the same cost as at 1cddc5a, found a median "
                    rf"({NUMBER}) × faster", same, len(runs), ratio)


def _check_postprocess_ab(new_commit: str, old_commit: str, new_runs: range, old_runs: range) -> None:
    """The Post-processing bullet's interleaved runs of `new_commit` against `old_commit`, in its sentence that
    begins "At <new> against <old>": every case's lengths and verification the same in all runs, each case's
    fastest run per commit, the medians of the runs' medians, and in how many cases the median run of the new
    commit is the faster."""
    bullet, d = _bullet("Post-processing"), _load("postprocess.json")
    start = bullet.index(f"At {new_commit} against {old_commit}")
    text = bullet[start:bullet.index(" cases.", start) + len(" cases.")]
    new = [d[f"{new_commit}-ab{i}"] for i in new_runs]
    old = [d[f"{old_commit}-ab{i}"] for i in old_runs]
    for c, rs in ((new_commit, new), (old_commit, old)):
        assert all(r["commit"] == c for r in rs)
    base = old[0]["records"]
    for r in new + old:
        assert all(a["lengths"] == b["lengths"] and a["verification"] == b["verification"] and a["success"]
                   for a, b in zip(base, r["records"], strict=True))
    expect(text, rf"pinned to one core \(`{old_commit}-ab({NUMBER})` … `{new_commit}-ab({NUMBER})`",
           min(old_runs), max(new_runs))
    expect(text, r"the same lengths and verifications in all (" + NUMBER + ") cases", len(base))
    explicit = [r["median_postprocess_s_explicit"] for r in new]
    expect(text, rf"one commit's run medians as far apart as ({NUMBER}) and ({NUMBER}) s explicit", min(explicit),
           max(explicit))

    def fastest(rs: list[dict]) -> list[float]:
        return [min(r["records"][j]["postprocess_s"] for r in rs) for j in range(len(base))]

    def median_run(rs: list[dict]) -> list[float]:
        return [float(np.median([r["records"][j]["postprocess_s"] for r in rs])) for j in range(len(base))]

    order = [[j for j, x in enumerate(base) if x["representation"] == rep and x["metric"] == "euclidean"]
             for rep in ("explicit", "implicit")] + [[j for j, x in enumerate(base) if x["metric"] == "kinetic"]]
    assert [len(o) for o in order] == [3, 3, 1]
    f_new, f_old = fastest(new), fastest(old)
    expect(text, rf"each case's fastest run ({NUMBER}), ({NUMBER}) and ({NUMBER}) s explicit \({old_commit}: "
                 rf"({NUMBER}), ({NUMBER}) and ({NUMBER}) s\), ({NUMBER}), ({NUMBER}) and ({NUMBER}) s implicit "
                 rf"\(({NUMBER}), ({NUMBER}) and ({NUMBER}) s\) and ({NUMBER}) s kinetic-energy \(({NUMBER}) s\)",
           *(f[j] for o in order[:2] for f in (f_new, f_old) for j in o), f_new[order[2][0]], f_old[order[2][0]])
    expect(text, rf"the runs' medians a median ({NUMBER}) s explicit \(({NUMBER}) s\) and ({NUMBER}) s implicit "
                 rf"\(({NUMBER}) s\)", *(float(np.median([r[f"median_postprocess_s_{rep}"] for r in rs]))
                                         for rep in ("explicit", "implicit") for rs in (new, old)))
    faster = sum(a < b for a, b in zip(median_run(new), median_run(old), strict=True))
    expect(text, rf"each case's median run faster in ({NUMBER}) of the ({NUMBER}) cases", faster, len(base))


def test_postprocess_ab_at_f965bde_equals_postprocess_json():
    _check_postprocess_ab("f965bde", "a906bb0", range(1, 7), range(1, 7))


def test_postprocess_ab_at_b8f55aa_equals_postprocess_json():
    """b8f55aa's six runs against 644de77's second to sixth (its first ran while numba compiled the worktree's
    implicit kernels)."""
    _check_postprocess_ab("b8f55aa", "644de77", range(1, 7), range(2, 7))


def test_postprocess_ab_at_7bf2342_equals_postprocess_json():
    """7bf2342's five runs (the projection's helpers inlined) against 295a664's five, interleaved."""
    _check_postprocess_ab("7bf2342", "295a664", range(1, 6), range(1, 6))


def test_postprocess_ab_at_08d4049_equals_postprocess_json():
    """08d4049's five runs (its bench warms up first) against 8e15b21's five, interleaved."""
    _check_postprocess_ab("08d4049", "8e15b21", range(1, 6), range(1, 6))


def test_postprocessing_at_f965bde_states_its_ten_trials():
    """The f965bde section against ee763fb's records of the same trials: every trial solved, first solutions of the
    same cost and their time ratio (the machine's speed), the post-processing medians per variant and their change,
    and the paper's checks on the 10 trials (implicit rows within 5 %, own-metric ordering and the problem where it
    fails, smoothed rows within 1 %)."""
    section = re.sub(r"\s+", " ", _readme_section("### Post-processing at f965bde, 10 trials × 10 s"))
    new, old = (RESULTS / r for r in re.findall(r"--out docs/results/(\S+?)`", section))
    records = {f: _by_key(f) for f in (new, old)}
    keys = list(records[new])
    assert len(keys) == 60 and all(k in records[old] for k in keys)
    runs = [(run, records[old][k]["planners"][v]) for k in keys for v, run in records[new][k]["planners"].items()]
    expect(section, rf"Every planner solved every trial \(({NUMBER}) of ({NUMBER})\)",
           sum(run["success"] for run, _ in runs), len(runs))
    same = [run["first_solution_s"] / was["first_solution_s"] for run, was in runs
            if run["history"] and was["history"] and run["history"][0][1] == pytest.approx(was["history"][0][1],
                                                                                          rel=1e-9)]
    expect(section, rf"all ({NUMBER}) first solutions have the same cost as at ee763fb, found a median ({NUMBER}) ×",
           len(same), float(np.median(same)))
    assert len(same) == len(runs)
    variants = ("explicit-euclidean", "explicit-flat", "explicit-kinetic", "implicit-euclidean", "implicit-kinetic")
    pp = {f: [float(np.median([records[f][k]["planners"][v]["postprocess_s"] for k in keys])) for v in variants]
          for f in (new, old)}
    change = [100 * (a / b - 1) for a, b in zip(pp[new], pp[old], strict=True)]
    assert max(change) == change[3] > 0  # "from ... more (implicit Euclidean)"
    expect(section, rf"({NUMBER}) s explicit Euclidean \(ee763fb, same trials: ({NUMBER}) s\), ({NUMBER}) s explicit "
                    rf"flat \(({NUMBER}) s\), ({NUMBER}) s explicit kinetic-energy \(({NUMBER}) s\), ({NUMBER}) s "
                    rf"implicit Euclidean \(({NUMBER}) s\) and ({NUMBER}) s implicit kinetic-energy \(({NUMBER}) s\): "
                    rf"from ({NUMBER}) % more \(implicit Euclidean\) to ({NUMBER}) % less, on a machine ({NUMBER}) % "
                    rf"slower by the first solutions",
           *(x for pair in zip(pp[new], pp[old], strict=True) for x in pair), max(change), -min(change),
           100 * (float(np.median(same)) - 1))
    assert min(pp[new]) > 0.5  # "every variant above the 0.5 s target"
    summary = _summary(new)
    expect(section, rf"Euclidean row ({NUMBER}) and ({NUMBER}), kinetic-energy row ({NUMBER}) and ({NUMBER}) "
                    rf"\(Euclidean and kinetic-energy measure\)",
           *(_implicit_within(summary, "planner", metric, m) for metric in ("euclidean", "kinetic")
             for m in ("euclidean", "kinetic")))
    blocks = ("planner:implicit", "planner:explicit", "smoothed:explicit", "smoothed:implicit")
    expect(section, rf"ordering on ({NUMBER}), ({NUMBER}), ({NUMBER}) and ({NUMBER}) of 6 problems",
           *(sum(bool(c["own"]) for c in summary["table_ii_checks"][b].values()) for b in blocks))
    failed = [p for p, c in summary["table_ii_checks"]["planner:implicit"].items() if not c["own"]]
    assert failed == ["B->M"]
    rows = summary["table_ii"]
    expect(section, rf"B→M median ({NUMBER}) under its own measure, against the implicit Euclidean planner's "
                    rf"({NUMBER})", rows["planner:implicit-kinetic"]["B->M"]["kinetic"],
           rows["planner:implicit-euclidean"]["B->M"]["kinetic"])
    _expect_smoother_agreement(section, new)


ONE_WORKER_VARIANTS = ("explicit-euclidean", "explicit-flat", "explicit-kinetic", "implicit-euclidean",
                      "implicit-kinetic")  # the order of the one-worker section's lists


def _one_worker_section() -> tuple[str, dict]:
    """The one-worker section at dbee605 (whitespace collapsed) and its planning JSON."""
    section = re.sub(r"\s+", " ", _readme_section("### Post-processing with one worker at dbee605"))
    return section, _load(re.search(r"--json docs/results/(\S+\.json)`", section).group(1))


def test_one_worker_postprocess_section_equals_its_files():
    """The one-worker section at dbee605: its planning JSON's trials, budget and successes, each variant's median
    post-processing over its runs, its problems' median range and its runs within 0.5 s, the dedbedf protocol's
    medians it is compared with, the machine's speed and the B->M rerun."""
    section, d = _one_worker_section()
    expect(section, rf"--trials ({NUMBER}) --budget ({NUMBER}) --workers 1", d["trials"], d["budget"])
    records = d["records"]
    expect(section, rf"Every run solved \(({NUMBER}) of ({NUMBER})\)", sum(r["success"] for r in records), len(records))
    assert all(r["success"] for r in records) and {r["seed"] for r in records} == set(range(d["trials"]))
    variants = ONE_WORKER_VARIANTS
    pp = {v: [r["postprocess_s"] for r in records if r["variant"] == v] for v in variants}
    expect(section, rf"over each variant's ({NUMBER}) runs: explicit Euclidean ({NUMBER}) s, flat ({NUMBER}) s and "
                    rf"kinetic-energy ({NUMBER}) s, implicit Euclidean ({NUMBER}) s and kinetic-energy ({NUMBER}) s",
           len(pp[variants[0]]), *(float(np.median(pp[v])) for v in variants))
    cells = {v: _range(list(d["results"][v].values()), "median_postprocess_s") for v in variants}
    expect(section, r"\(the problems' medians " + ", ".join([rf"({NUMBER})–({NUMBER})"] * 4)
           + rf" and ({NUMBER})–({NUMBER}) s\)", *(x for v in variants for x in cells[v]))
    expect(section, r"Runs at most 0.5 s: " + ", ".join([rf"({NUMBER})"] * 4) + rf" and ({NUMBER}) of ({NUMBER})",
           *(sum(x <= 0.5 for x in pp[v]) for v in variants), len(pp[variants[0]]))
    dedbedf = re.sub(r"\s+", " ", _readme_section("### The 20 × 10 s protocol at dedbedf"))
    protocol = RESULTS / re.search(r"--out docs/results/(\S+?)`", dedbedf).group(1)
    old = _lines(protocol / "results.jsonl")
    expect(section, rf"over its ({NUMBER}) trials with other seeds \(" + ", ".join([rf"({NUMBER})"] * 4)
           + rf" and ({NUMBER}) s\)", len(old),
           *(float(np.median([r["planners"][v]["postprocess_s"] for r in old])) for v in variants))
    phi = [r["phi"]["median_us"] for runs in _load("kernels_ab_dbee605.json")["runs"].values() for r in runs]
    expect(section, rf"both sides\) φ took ({NUMBER})–({NUMBER}) µs, a spread of ({NUMBER}) ×", min(phi), max(phi),
           max(phi) / min(phi))
    here = [r for r in records if r["variant"] == "implicit-euclidean" and r["problem"] == "B->M"]
    there = [r["planners"]["implicit-euclidean"] for r in old if r["problem"] == "B->M"]
    expect(section, rf"planner's ({NUMBER}) protocol trials post-processed in ({NUMBER})–({NUMBER}) s, its ({NUMBER}) "
                    rf"runs here in ({NUMBER})–({NUMBER}) s, with paths of the same class \(({NUMBER})–({NUMBER}) "
                    rf"against ({NUMBER})–({NUMBER})\)", len(there), *_range(there, "postprocess_s"), len(here),
           *_range(here, "postprocess_s"), *_range(there, "length_euclidean"), *_range(here, "length_euclidean"))
    rerun = _load("bench_planning_dbee605_4x10s_bm_rerun.json")
    assert len(rerun["records"]) == 20 and all(r["success"] for r in rerun["records"])
    fast = [rerun["results"][v]["B->M"]["median_postprocess_s"] for v in variants]
    slow = [d["results"][v]["B->M"]["median_postprocess_s"] for v in variants]
    expect(section, rf"with φ at ({NUMBER}) and ({NUMBER}) µs just before and after", rerun["phi_probe_us"]["before"],
           rerun["phi_probe_us"]["after"])
    five = ", ".join([rf"({NUMBER})"] * 4) + rf" and ({NUMBER}) s"
    expect(section, rf"B→M medians {five} \(the variants in the order above\) against the sweep's {five}", *fast, *slow)
    expect(section, rf"took ({NUMBER}) and ({NUMBER}) % less, and the explicit kinetic-energy planner's stayed above "
                    r"0.5", 100 * (1 - fast[3] / slow[3]), 100 * (1 - fast[4] / slow[4]))
    assert min(fast[2], slow[2]) > 0.5


def test_one_worker_section_states_its_first_solutions_and_table_ii():
    """The one-worker section's first solutions (per-problem medians per variant, the problems within each
    representation's target) and its Table II count."""
    section, d = _one_worker_section()
    variants = ONE_WORKER_VARIANTS
    first = {v: _range(list(d["results"][v].values()), "median_first_solution_s") for v in variants}
    expect(section, rf"explicit Euclidean ({NUMBER})–({NUMBER}) s, kinetic-energy ({NUMBER})–({NUMBER}) s, flat "
                    rf"({NUMBER})–({NUMBER}) s, implicit Euclidean ({NUMBER})–({NUMBER}) s and kinetic-energy "
                    rf"({NUMBER})–({NUMBER}) s", *first["explicit-euclidean"], *first["explicit-kinetic"],
           *first["explicit-flat"], *first["implicit-euclidean"], *first["implicit-kinetic"])
    met = {v: sum(c["median_first_solution_s"] <= (0.05 if v.startswith("explicit") else 0.2)
                  for c in d["results"][v].values()) for v in variants}
    expect(section, rf"met on ({NUMBER}) of 6 problems by the explicit Euclidean planner \(M→B ({NUMBER}) s\), on "
                    rf"({NUMBER}) of 6 by the explicit kinetic-energy one, on ({NUMBER}) of 6 by the flat one, and on "
                    rf"({NUMBER}) of 6 by each implicit one", met["explicit-euclidean"],
           d["results"]["explicit-euclidean"]["M->B"]["median_first_solution_s"], met["explicit-kinetic"],
           met["explicit-flat"], met["implicit-euclidean"])
    assert met["implicit-euclidean"] == met["implicit-kinetic"]
    prop = d["table_ii_property"]
    expect(section, rf"its property holds on ({NUMBER}) of ({NUMBER}) problems here",
           sum(v is True for v in prop.values()), len(prop))


def test_one_worker_section_states_the_kinetic_energy_profile():
    """The one-worker section's split of B->M's explicit kinetic-energy post-processing, as the profile holds it."""
    section, _ = _one_worker_section()
    profile = _load("postprocess_profile_dbee605.json")
    case = next(r for r in profile["records"] if (r["problem"], r["representation"], r["metric"]) ==
                ("B->M", "explicit", "kinetic"))
    own = {t["function"].split("(")[1].rstrip(")"): t for t in case["profile"]["top_by_own_time"]}
    expect(section, rf"objective takes ({NUMBER}) of the profiled ({NUMBER}) s in ({NUMBER}) evaluations \(the route "
                    r"ranking's two rounds on each of the three candidates",
           own["explicit_objective"]["cumtime"], case["profile"]["cumulative_s"]["postprocess"],
           own["explicit_objective"]["calls"])
    assert case["candidates"] == 3
    expect(section, rf"the compiled curve costs ({NUMBER}) s and the edge checks ({NUMBER}) s",
           own["chart_curve_costs"]["cumtime"], own["explicit_edge"]["cumtime"])
