"""Independent engine check: our exact method against SCIP on the same exported model.

For each scenario (straight legs): our method (``AllocationMILP``: HiGHS with breakpoint
refinement, build included) runs within ``--time-limit``; its final model is exported as MPS
(``AllocationMILP.write``, what ``missionopt export`` writes) and that same file is solved by
SCIP (pyscipopt, defaults, one thread) and by HiGHS alone (one thread, our MIP gap), each
within the same ``--time-limit``. Reported per instance: status, optimum or bound, whether the
optima agree (relative 1e-6 when both are proven) and CPU and wall time; the summary gives
SCIP's time over ours. ``milp-cg`` (the exact method at the paper's sizes: route bound,
fixing, the MILP on what is left) runs on the same instance within the same limit beside
them; its optimum is checked against the others' and its time is a ratio against SCIP's.

SCIP solves the *final* chord model, whose breakpoints our refinement found: where the
refinement needed several rounds that is one single solve of the last round's model, so the
ratio SCIP / ours favours SCIP; SCIP / HiGHS-on-file is the like-for-like engine ratio.

Usage (pyscipopt is the ``exact`` extra: ``pip install -e ".[exact]"``)::

    python benchmarks/milp/engines.py benchmarks/small benchmarks/paper-mc/mc-6x10-*.toml
        [--time-limit 60] [--out benchmarks/milp/engines.json]
    python benchmarks/milp/engines.py --table benchmarks/milp/engines-*.json   # docs table

Time limits are wall time (SCIP's default clock, HiGHS's only one); CPU time is reported too,
the fairer measure on a shared machine.
"""

from __future__ import annotations

import argparse
import itertools
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import highspy
import pyscipopt

from missionopt.allocation import AllocationProblem, allocate, straight_legs
from missionopt.allocation.milp import AllocationMILP
from missionopt.results import status_word
from missionopt.scenario import load_scenario

AGREE = 1e-6


def _scenarios(paths: list[str]) -> list[Path]:
    files: list[Path] = []
    for text in paths:
        path = Path(text)
        files.extend(sorted(p for p in path.glob("*.toml") if p.name != "suite.toml")
                     if path.is_dir() else [path])
    return files


def _timed(run: Any) -> tuple[Any, float, float]:
    wall, cpu = time.perf_counter(), time.process_time()
    value = run()
    return value, time.perf_counter() - wall, time.process_time() - cpu


def ours(problem: AllocationProblem, limit: float, model_file: Path) -> dict[str, Any]:
    def run() -> Any:
        milp = AllocationMILP(problem)
        return milp, milp.solve(max(0.0, limit - milp.build_time), seed=0)

    (milp, result), wall, cpu = _timed(run)
    milp.write(model_file, "mps")
    return {"status": status_word(result.termination, result.solution_status),
            "plan": result.info["utility"], "bound": result.bound,
            "wall": wall, "cpu": cpu, "iterations": result.info["iterations"]}


def milp_cg(problem: AllocationProblem, limit: float) -> dict[str, Any]:
    result, wall, cpu = _timed(lambda: allocate(problem, "milp-cg", seed=0, time_limit=limit))
    return {"status": status_word(result.termination, result.solution_status),
            "plan": result.info.get("utility"), "bound": result.bound,
            "wall": wall, "cpu": cpu}


def scip(model_file: Path, limit: float) -> dict[str, Any]:
    model = pyscipopt.Model()
    model.hideOutput()
    model.setParam("limits/time", limit)
    model.setParam("parallel/maxnthreads", 1)

    def run() -> None:
        model.readProblem(str(model_file))
        model.optimize()

    _, wall, cpu = _timed(run)
    status = model.getStatus()
    found = model.getNSols() > 0
    return {"status": status, "plan": model.getObjVal() if found else None,
            "bound": model.getDualbound(), "wall": wall, "cpu": cpu}


def highs_file(model_file: Path, limit: float) -> dict[str, Any]:
    highs = highspy.Highs()
    for option, value in (("output_flag", False), ("threads", 1), ("time_limit", limit),
                          ("random_seed", 0), ("mip_rel_gap", 1e-7), ("mip_abs_gap", 1e-9)):
        highs.setOptionValue(option, value)

    def run() -> None:
        highs.readModel(str(model_file))
        highs.run()

    _, wall, cpu = _timed(run)
    info = highs.getInfo()
    status = {highspy.HighsModelStatus.kOptimal: "optimal",
              highspy.HighsModelStatus.kTimeLimit: "time_limit"}.get(
        highs.getModelStatus(), str(highs.getModelStatus()))
    return {"status": status,
            "plan": info.objective_function_value if info.primal_solution_status else None,
            "bound": info.mip_dual_bound, "wall": wall, "cpu": cpu}


def _agree(a: dict[str, Any], b: dict[str, Any]) -> bool | None:
    if a["status"] != "optimal" or b["status"] != "optimal":
        return None
    scale = max(1.0, abs(a["bound"]))
    return abs(a["bound"] - b["bound"]) <= AGREE * scale


def _consistent(a: dict[str, Any], b: dict[str, Any]) -> bool:
    """Neither solver's plan lies above the other's bound (a bound below a plan is a bug)."""
    def fits(plan: float | None, bound: float | None) -> bool:
        return plan is None or bound is None or plan <= bound + AGREE * max(1.0, abs(bound))

    return fits(a["plan"], b["bound"]) and fits(b["plan"], a["bound"])


def _all_consistent(row: dict[str, Any]) -> bool:
    runs = [row[k] for k in ("milp_cg", "ours", "highs_file", "scip") if row.get(k)]
    return all(_consistent(a, b) for a, b in itertools.combinations(runs, 2))


def _cell(run: dict[str, Any] | None) -> str:
    if run is None:
        return "-"
    if run["status"] == "optimal":
        return f"optimal {run['bound']:.4f}"
    plan = "none" if run["plan"] is None else f"{run['plan']:.4f}"
    return f"{run['status']}: {plan} / {run['bound']:.4f}"


def table(rows: list[dict[str, Any]]) -> str:
    """The Markdown table of ``docs/milp.md``: plan / bound where not proven, CPU seconds."""
    lines = ["| instance | milp-cg | CPU s | ours (HiGHS + refinement) | CPU s | HiGHS on the "
             "file | CPU s | SCIP on the file | CPU s | optima agree | consistent |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        o, h, s, cg = r["ours"], r["highs_file"], r["scip"], r.get("milp_cg")
        agree = {True: "yes", False: "NO", None: "-"}[r["scip_agrees"]]
        lines.append(f"| {r['instance']} | {_cell(cg)} | "
                     f"{'-' if cg is None else format(cg['cpu'], '.1f')} | {_cell(o)} | "
                     f"{o['cpu']:.1f} | {_cell(h)} | {h['cpu']:.1f} | {_cell(s)} | "
                     f"{s['cpu']:.1f} | {agree} | {'yes' if _all_consistent(r) else 'NO'} |")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("instances", nargs="+", help="scenario files or folders")
    parser.add_argument("--time-limit", type=float, default=60.0)
    parser.add_argument("--out", type=Path, default=None, help="rows as JSON")
    parser.add_argument("--table", action="store_true",
                        help="the instances are JSON files of earlier runs: print their table")
    args = parser.parse_args()
    if args.table:
        print(table([r for f in args.instances for r in json.loads(Path(f).read_text())["rows"]]))
        return 0
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        for path in _scenarios(args.instances):
            scenario = load_scenario(path)
            problem = AllocationProblem.from_scenario(scenario, straight_legs(scenario))
            model_file = Path(folder) / f"{path.stem}.mps"
            row = {"instance": path.stem, "milp_cg": milp_cg(problem, args.time_limit),
                   "ours": ours(problem, args.time_limit, model_file)}
            row["highs_file"] = highs_file(model_file, args.time_limit)
            row["scip"] = scip(model_file, args.time_limit)
            row["scip_agrees"] = _agree(row["ours"], row["scip"])
            row["highs_file_agrees"] = _agree(row["ours"], row["highs_file"])
            row["milp_cg_agrees"] = _agree(row["milp_cg"], row["scip"])
            row["consistent"] = _all_consistent(row)
            rows.append(row)
            o, s, h, cg = row["ours"], row["scip"], row["highs_file"], row["milp_cg"]
            print(f"{path.stem:18} milp-cg {cg['status']:10} {cg['bound']:11.4f} "
                  f"{cg['cpu']:7.1f}s | ours {o['status']:10} {o['bound']:11.4f} {o['cpu']:7.1f}s"
                  f" | highs-file {h['status']:10} {h['cpu']:7.1f}s"
                  f" | scip {s['status']:10} {s['bound']:11.4f} {s['cpu']:7.1f}s"
                  f" | agree {row['scip_agrees']}", flush=True)
    if args.out:
        args.out.write_text(json.dumps({"time_limit": args.time_limit, "rows": rows},
                                       indent=1) + "\n")
    both = [r for r in rows if r["scip_agrees"] is not None]
    if both:
        ratio = statistics.median(r["scip"]["cpu"] / max(r["ours"]["cpu"], 1e-3) for r in both)
        engine = statistics.median([r["scip"]["cpu"] / max(r["highs_file"]["cpu"], 1e-3)
                                    for r in both if r["highs_file"]["status"] == "optimal"]
                                   or [float("nan")])
        print(f"{len(both)} of {len(rows)} proven by both; optima agree on "
              f"{sum(bool(r['scip_agrees']) for r in both)}; median CPU ratio SCIP / ours "
              f"{ratio:.2f}, SCIP / HiGHS on the same file {engine:.2f}")
    for r in rows:
        cg, s = r.get("milp_cg"), r["scip"]
        if cg is not None and cg["status"] == "optimal":
            agree = {True: "optima agree", False: "OPTIMA DIFFER", None: "no proof by SCIP"}
            print(f"{r['instance']}: milp-cg proven in {cg['cpu']:.1f} s CPU, SCIP {s['status']}"
                  f" in {s['cpu']:.1f} s ({agree[r['milp_cg_agrees']]}): SCIP / milp-cg "
                  f"{s['cpu'] / max(cg['cpu'], 1e-3):.1f}")
    return 0 if all(r["scip_agrees"] is not False and r.get("milp_cg_agrees") is not False
                    and r["consistent"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
