"""Bench results: certified bounds and gaps per instance, summary tables, files and figures.

Per comparison group (suite, instance, estimator, planner, seed index) the *bound* is the
lowest upper bound certified by any run there (an exact method's, milp or milp-cg, also when
it stopped at its time or iteration limit); ``bound_solver`` names the run(s) that gave it.
A feasible run's *gap* is :func:`missionopt.results.relative_gap`,
``(bound - utility) / max(|bound|, 1e-9)``, on the estimated utility, which is what the bound
certifies. ``gap_kind`` is ``optimal`` when a run in the group proved optimality (the gap is
then a true optimality gap) and ``bound`` when the bound comes from a MILP stopped before
the gap closed (the true gap is at most this). Infeasible, errored and skipped runs have no
gap and are counted apart in the summary, never averaged.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import itertools
import json
import statistics
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..jsonsafe import finite
from ..results import relative_gap
from ..scenario import write_atomic
from .dynamic import DYNAMIC_COLUMNS
from .suites import Suite

if TYPE_CHECKING:
    from .runner import BenchOptions

CSV_COLUMNS = ("suite", "instance", "solver", "seed", "status", "termination",
               "solution_status", "feasible", "utility",
               "planned_utility", "mission_time", "runtime", "bound", "bound_solver", "gap",
               "gap_kind",
               "best", "n_uavs", "n_targets", "estimator", "planner", "solver_status",
               "solver_bound", "run_seed", "time_limit", "estimate_time", "message",
               *DYNAMIC_COLUMNS)
# gaps.csv: one line per run (instance, solver, seed), the numbers a gap table needs.
GAP_COLUMNS = ("suite", "instance", "n_uavs", "n_targets", "estimator", "planner", "seed",
               "solver", "status", "utility", "bound", "bound_solver", "gap", "gap_kind",
               "best", "runtime")
# The files finalize writes into --out besides results.jsonl (checked before a sweep starts).
REPORT_FILES = ("results.csv", "results.json", "gaps.csv", "report.html", "summary.txt")
FIGURES_FOLDER = "figures"
BEST_TOLERANCE = 1e-6  # relative: utilities this close to the group's best all count as best

GroupKey = tuple[str, str, str, str, int]


def group_key(row: Mapping[str, Any]) -> GroupKey:
    return (row["suite"], row["instance"], row["estimator"], row["planner"], int(row["seed"]))


def add_gaps(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Rows with ``bound``, ``bound_solver``, ``gap``, ``gap_kind`` and ``best`` filled in,
    sorted by key."""
    groups: dict[GroupKey, list[dict[str, Any]]] = defaultdict(list)
    for row in rows:
        groups[group_key(row)].append(dict(row))
    out = []
    for key in sorted(groups):
        members = sorted(groups[key], key=lambda r: r["solver"])
        # A solver's bound is certified however it stopped (the MILP's after its iteration
        # cap too, which an older rule dropped); error and skipped rows hold none.
        certified = [r for r in members if r.get("solver_bound") is not None
                     and r["status"] not in ("error", "skipped")]
        bound = min((float(r["solver_bound"]) for r in certified), default=None)
        by = None if bound is None else ", ".join(
            r["solver"] for r in certified if float(r["solver_bound"]) == bound)
        kind = None
        if bound is not None:
            kind = "optimal" if any(r["status"] == "optimal" for r in certified) else "bound"
        scores = [r["utility"] for r in members if r["feasible"] and r["utility"] is not None]
        top = max(scores, default=None)
        for row in members:
            utility = row["utility"] if row["feasible"] else None
            row["bound"] = bound
            row["bound_solver"] = by
            row["gap"] = relative_gap(bound, utility)
            row["gap_kind"] = kind if row["gap"] is not None else None
            row["best"] = None if utility is None or top is None else \
                bool(utility >= top - BEST_TOLERANCE * max(1.0, abs(top)))
            out.append(row)
    return out


def _size_key(size: str) -> tuple[int, int]:
    n, m = size.split("x")
    return (int(n), int(m))


def _mean(values: Sequence[float]) -> float | None:
    return statistics.fmean(values) if values else None


def _median(values: Sequence[float]) -> float | None:
    return statistics.median(values) if values else None


def summarise(rows: Sequence[Mapping[str, Any]], solvers: Sequence[str] = ()
              ) -> list[dict[str, Any]]:
    """One record per (suite, size, estimator, planner, solver): counts by outcome, gap mean,
    median and max over feasible runs with a bound, how often the solver was best, runtime."""
    cells: dict[tuple[str, str, str, str, str], list[Mapping[str, Any]]] = defaultdict(list)
    for row in rows:
        size = f"{row['n_uavs']}x{row['n_targets']}"
        cells[(row["suite"], size, row["estimator"], row["planner"], row["solver"])].append(row)
    order = {s: n for n, s in enumerate(solvers)}
    keys = sorted(cells, key=lambda k: (k[0], _size_key(k[1]), k[2], k[3],
                                        order.get(k[4], len(order)), k[4]))
    summary = []
    for key in keys:
        cell = cells[key]
        feasible = [r for r in cell if r["feasible"]]
        gaps = [r["gap"] for r in feasible if r["gap"] is not None]
        kinds = {r["gap_kind"] for r in feasible if r["gap"] is not None}
        runtimes = [r["runtime"] for r in cell if r["runtime"] is not None
                    and r["status"] not in ("error", "skipped")]
        shown = [r["planned_utility"] if r["planned_utility"] is not None else r["utility"]
                 for r in feasible]
        summary.append({
            "suite": key[0], "size": key[1], "estimator": key[2], "planner": key[3],
            "solver": key[4], "runs": len(cell), "feasible": len(feasible),
            "optimal": sum(r["status"] == "optimal" for r in cell),
            "time_limit": sum(r["status"] == "time_limit" for r in cell),
            "infeasible": sum(r["status"] not in ("error", "skipped") and not r["feasible"]
                              for r in cell),
            "errors": sum(r["status"] == "error" for r in cell),
            "skipped": sum(r["status"] == "skipped" for r in cell),
            "gap_mean": _mean(gaps), "gap_median": _median(gaps),
            "gap_max": max(gaps, default=None),
            "gap_kind": None if not kinds else kinds.pop() if len(kinds) == 1 else "mixed",
            "best": sum(bool(r["best"]) for r in cell),
            "utility_mean": _mean([u for u in shown if u is not None]),
            "mission_time_mean": _mean([r["mission_time"] for r in feasible
                                        if r["mission_time"] is not None]),
            "runtime_mean": _mean(runtimes), "runtime_median": _median(runtimes),
        })
    return summary


def _fmt(value: Any, spec: str = ".3g") -> str:
    if value is None:
        return "-"
    return format(value, spec)


def bound_solvers(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The solvers whose bounds the gaps of ``rows`` are measured against, in name order."""
    return sorted({name.strip() for r in rows if r.get("bound_solver")
                   for name in str(r["bound_solver"]).split(",")})


def format_summary(summary: Sequence[Mapping[str, Any]], bound_by: Sequence[str] = ()
                   ) -> str:
    """The summary as a text table, headed by the estimator and planner it was measured with;
    gaps marked ``*`` are bound gaps (no run proved the optimum). ``bound_by`` names the
    solvers that gave the bounds (see :func:`bound_solvers`)."""
    header = ("suite", "size", "solver", "runs", "ok", "opt", "infeas", "err", "skip",
              "gap mean", "gap med", "gap max", "best", "utility", "t mission", "runtime")
    lines = []
    multi = len({(s["estimator"], s["planner"]) for s in summary}) > 1
    for s in summary:
        mark = "*" if s["gap_kind"] in ("bound", "mixed") else ""
        solver = f"{s['solver']} [{s['estimator']}/{s['planner']}]" if multi else s["solver"]
        lines.append((s["suite"], s["size"], solver, str(s["runs"]), str(s["feasible"]),
                      str(s["optimal"]), str(s["infeasible"]), str(s["errors"]),
                      str(s["skipped"]), _fmt(s["gap_mean"], ".2%") + mark,
                      _fmt(s["gap_median"], ".2%") + mark, _fmt(s["gap_max"], ".2%") + mark,
                      f"{s['best']}/{s['runs']}", _fmt(s["utility_mean"], ".2f"),
                      _fmt(s["mission_time_mean"], ".1f"), _fmt(s["runtime_mean"], ".2f")))
    widths = [max(len(h), *(len(line[c]) for line in lines)) if lines else len(h)
              for c, h in enumerate(header)]
    pairs = sorted({(s["estimator"], s["planner"]) for s in summary})
    text = [f"estimator {pairs[0][0]}, planner {pairs[0][1]}: every utility, gap and "
            "time below is on its leg lengths and plans" if len(pairs) == 1 else
            "estimator/planner in brackets after each solver: "
            + ", ".join(f"{e}/{p}" for e, p in pairs)] if pairs else []
    text.append("  ".join(h.ljust(w) if c < 3 else h.rjust(w)
                          for c, (h, w) in enumerate(zip(header, widths, strict=True))))
    previous = None
    for line in lines:
        if previous is not None and line[:2] != previous:
            text.append("")
        previous = line[:2]
        text.append("  ".join(v.ljust(w) if c < 3 else v.rjust(w)
                              for c, (v, w) in enumerate(zip(line, widths, strict=True))))
    source = ", ".join(bound_by) if bound_by else "none in these rows"
    text.append(f"gap = (bound - utility) / |bound| against the lowest bound certified on the "
                f"instance (by {source}); * = bound gap (no run proved the optimum); runtime "
                "in s, mean; utility and mission time: means over feasible runs only")
    return "\n".join(text)


def csv_text(rows: Sequence[Mapping[str, Any]], columns: Sequence[str] = CSV_COLUMNS) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow(["" if row.get(c) is None else
                         repr(row[c]) if isinstance(row[c], float) else row[c]
                         for c in columns])
    return buffer.getvalue()


# ---------------------------------------------------------------------------- figures

_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")
_LINESTYLES = ("-", "--", "-.", ":")
_DODGE = 0.06  # of the tick spacing: solvers' points sit this far apart, none hides another


def _curve_label(row: Mapping[str, Any], multi: bool) -> str:
    return f"{row['solver']} ({row['estimator']}/{row['planner']})" if multi else row["solver"]


def _shown_value(row: Mapping[str, Any], metric: str) -> float | None:
    if metric == "utility" and row.get("planned_utility") is not None:
        return float(row["planned_utility"])
    value = row[metric]
    return None if value is None else float(value)


def _instance(row: Mapping[str, Any]) -> tuple[str, str, int]:
    return (str(row["suite"]), str(row["instance"]), int(row["seed"]))


def common_instances(rows: Sequence[Mapping[str, Any]], multi: bool
                     ) -> dict[tuple[int, int], tuple[set[tuple[str, str, int]], int]]:
    """Per size (UAVs, targets): the instances (suite, instance, seed index) on which every
    curve with a run at that size has a feasible run, and how many instances the size has.
    Means compare curves on these only: a solver's mean over the one instance it solved must
    not stand beside another's mean over three."""
    by_size: dict[tuple[int, int], list[Mapping[str, Any]]] = defaultdict(list)
    for row in rows:
        by_size[(int(row["n_uavs"]), int(row["n_targets"]))].append(row)
    common = {}
    for size, mine in by_size.items():
        curves = {_curve_label(r, multi) for r in mine}
        solved: dict[tuple[str, str, int], set[str]] = defaultdict(set)
        for row in mine:
            if row["feasible"]:
                solved[_instance(row)].add(_curve_label(row, multi))
        common[size] = ({k for k, done in solved.items() if done == curves},
                        len({_instance(r) for r in mine}))
    return common


def plot_against_targets(rows: Sequence[Mapping[str, Any]], metric: str, ax: Any,
                         curves: Sequence[str] | None = None) -> None:
    """Mean ``metric`` (``mission_time`` or ``utility``) against the number of targets, one
    line per solver (the paper's Figs. 6 and 7), over the instances every solver with a run
    at that size solved feasibly (:func:`common_instances`); a tick reads ``targets`` over
    ``instances in the means/instances``. Each solver has its own marker and line style and
    a small sideways offset, so coinciding solvers stay visible. ``curves`` fixes the solver
    order (and so each solver's style) across the axes of one figure. ``rows``: runs that
    ran (errors count as not solved; skipped rows are left out)."""
    multi = len({(r["estimator"], r["planner"]) for r in rows}) > 1
    common = common_instances(rows, multi)
    points: dict[str, dict[int, list[float]]] = defaultdict(lambda: defaultdict(list))
    for row in rows:
        size = (int(row["n_uavs"]), int(row["n_targets"]))
        if not row["feasible"] or _instance(row) not in common[size][0]:
            continue
        value = _shown_value(row, metric)
        if value is not None:
            points[_curve_label(row, multi)][int(row["n_targets"])].append(value)
    labels = list(curves) if curves is not None else sorted(points)
    ticks = sorted({int(r["n_targets"]) for r in rows})
    spacing = min((b - a for a, b in itertools.pairwise(ticks)), default=1)
    for k, label in enumerate(labels):
        if label not in points:
            continue
        sizes = sorted(points[label])
        offset = (k - (len(labels) - 1) / 2) * _DODGE * spacing
        ax.plot([m + offset for m in sizes],
                [statistics.fmean(points[label][m]) for m in sizes],
                marker=_MARKERS[k % len(_MARKERS)], linestyle=_LINESTYLES[k % len(_LINESTYLES)],
                color=f"C{k % 10}", label=label, markerfacecolor="none", markersize=7)
    fleets = {int(r["n_uavs"]) for r in rows}
    shown = {m: [common[(n, m)] for n in fleets if (n, m) in common] for m in ticks}
    ax.set_xticks(ticks, [f"{m}\n{sum(len(c[0]) for c in shown[m])}/"
                          f"{sum(c[1] for c in shown[m])}" for m in ticks])
    if ticks:  # half a spacing either side: one target count alone must not be zoomed into
        ax.set_xlim(ticks[0] - spacing / 2, ticks[-1] + spacing / 2)
    ax.set_xlabel("number of targets\n(instances in the means / instances)")
    ax.set_ylabel({"mission_time": "mean mission time (s)",
                   "utility": "mean system utility"}[metric])
    ax.grid(True, alpha=0.3)


def _feasible_counts(rows: Sequence[Mapping[str, Any]], multi: bool) -> dict[str, str]:
    """Per curve, how many of its runs were feasible (infeasible runs are not in the means)."""
    runs: dict[str, list[bool]] = defaultdict(list)
    for row in rows:
        runs[_curve_label(row, multi)].append(bool(row["feasible"]))
    return {label: f"{label}: {sum(flags)}/{len(flags)} feasible"
            for label, flags in runs.items()}


def targets_figure(rows: Sequence[Mapping[str, Any]], suite: str) -> Any:
    """Mission time (top) and utility (bottom) against the number of targets, one column
    per UAV count (never averaged over it), each point a mean over the instances every solver
    shown solved feasibly; the legend counts each solver's feasible runs. ``rows``: runs that
    ran (errored runs count as unsolved; no skipped rows)."""
    from matplotlib.figure import Figure

    fleets = sorted({int(r["n_uavs"]) for r in rows})
    multi = len({(r["estimator"], r["planner"]) for r in rows}) > 1
    curves = sorted({_curve_label(r, multi) for r in rows})
    figure = Figure(figsize=(max(3.6 * len(fleets), 6.0), 7.0), layout="constrained")
    axes = figure.subplots(2, len(fleets), squeeze=False)
    for c, n in enumerate(fleets):
        mine = [r for r in rows if int(r["n_uavs"]) == n]
        plot_against_targets(mine, "mission_time", axes[0][c], curves)
        plot_against_targets(mine, "utility", axes[1][c], curves)
        axes[0][c].set_title(f"{n} UAVs")
        if c:
            axes[0][c].set_ylabel("")
            axes[1][c].set_ylabel("")
    handles: dict[str, Any] = {}
    for ax in axes.flat:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(label, handle)
    counts = _feasible_counts(rows, multi)
    ordered = [label for label in curves if label in handles]
    figure.legend([handles[label] for label in ordered], [counts[label] for label in ordered],
                  loc="outside lower center", ncols=min(len(ordered), 4) or 1,
                  fontsize="small")
    figure.suptitle(f"{suite}: mission time and utility, means over the instances every "
                    "solver shown solved feasibly")
    return figure


def plot_gap_distribution(rows: Sequence[Mapping[str, Any]], ax: Any) -> None:
    """Each solver's gaps as points (filled: proven gap against an optimum; hollow: bound
    gap, the true gap is at most this) over a box plot of all of them; the tick labels count
    the runs without a gap (infeasible, errored, no bound)."""
    import numpy as np

    names = sorted({r["solver"] for r in rows if r["status"] != "skipped"})
    rng = np.random.default_rng(0)  # jitter only: the figure is the same on every run
    for k, name in enumerate(names, 1):
        mine = [r for r in rows if r["solver"] == name]
        gaps = [100.0 * float(r["gap"]) for r in mine if r.get("gap") is not None]
        if gaps:
            ax.boxplot([gaps], positions=[k], widths=0.5, showfliers=False,
                       medianprops={"color": "0.3"}, boxprops={"color": "0.6"},
                       whiskerprops={"color": "0.6"}, capprops={"color": "0.6"})
        for kind, face in (("optimal", f"C{(k - 1) % 10}"), ("bound", "none")):
            values = [100.0 * float(r["gap"]) for r in mine if r.get("gap_kind") == kind]
            if values:
                ax.scatter(k + rng.uniform(-0.15, 0.15, len(values)), values, s=18,
                           facecolors=face, edgecolors=f"C{(k - 1) % 10}", zorder=3,
                           label=None)
    ticks = []
    for name in names:
        mine = [r for r in rows if r["solver"] == name and r["status"] != "skipped"]
        infeasible = sum(r["status"] != "error" and not r["feasible"] for r in mine)
        errors = sum(r["status"] == "error" for r in mine)
        gaps = sum(r.get("gap") is not None for r in mine)
        ticks.append(f"{name}\n{gaps} gaps\n{infeasible} infeasible"
                     + (f"\n{errors} errors" if errors else ""))
    ax.set_xticks(range(1, len(names) + 1), ticks, fontsize="small")
    ax.set_xlim(0.4, len(names) + 0.6)
    ax.scatter([], [], s=18, facecolors="0.3", edgecolors="0.3", label="proven gap (optimum)")
    ax.scatter([], [], s=18, facecolors="none", edgecolors="0.3",
               label="bound gap (optimum not proven)")
    ax.legend(fontsize="small", loc="upper left")
    ax.set_ylabel("gap to the best certified bound (%)")
    ax.grid(True, axis="y", alpha=0.3)


def _png(figure: Any) -> bytes:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110, bbox_inches="tight")
    return buffer.getvalue()


def render_figures(rows: Sequence[Mapping[str, Any]]) -> dict[str, bytes]:
    """PNG bytes by file name: per suite with two or more target counts,
    ``<suite>-vs-targets.png`` (runs that ran, an errored one counting as unsolved; skipped
    rows are not runs); over all suites with a gap, ``gap-distribution.png``."""
    from matplotlib.figure import Figure

    rendered = {}
    for suite in sorted({r["suite"] for r in rows}):
        mine = [r for r in rows if r["suite"] == suite and r["status"] != "skipped"]
        if len({r["n_targets"] for r in mine if r["feasible"]}) >= 2:
            rendered[f"{suite}-vs-targets.png"] = _png(targets_figure(mine, suite))
    if any(r.get("gap") is not None for r in rows):
        names = {r["solver"] for r in rows if r["status"] != "skipped"}
        figure = Figure(figsize=(1.6 * len(names) + 2.5, 4.6), layout="constrained")
        ax = figure.subplots()
        plot_gap_distribution(rows, ax)
        ax.set_title("gaps to the best certified bound")
        rendered["gap-distribution.png"] = _png(figure)
    return rendered


# ---------------------------------------------------------------------------- report


@dataclass
class BenchReport:
    """A finished sweep: rows with gaps, the summary, the files written, the error count;
    ``ran`` counts the runs made now (not skipped rows, not rows from the log);
    ``bad_instances`` holds the validation error of each instance file that is not a valid
    scenario (its runs are error rows); ``rebuilt``: the report of an existing log
    (``--report-only``), nothing run."""

    rows: list[dict[str, Any]]
    summary: list[dict[str, Any]]
    out: Path
    files: list[Path] = field(default_factory=list)
    ran: int = 0
    elapsed: float = 0.0
    bad_instances: list[str] = field(default_factory=list)
    rebuilt: bool = False

    @property
    def runs(self) -> int:
        """Rows of solver runs: every row but the skipped ones."""
        return len(self.rows) - self.skipped

    @property
    def errors(self) -> int:
        return sum(r["status"] == "error" for r in self.rows)

    @property
    def skipped(self) -> int:
        return sum(r["status"] == "skipped" for r in self.rows)

    @property
    def infeasible(self) -> int:
        return sum(r["status"] not in ("error", "skipped") and not r["feasible"]
                   for r in self.rows)

    def summary_text(self) -> str:
        from .dynamic import dynamic_summary, format_dynamic_summary

        return (format_summary(self.summary, bound_solvers(self.rows))
                + format_dynamic_summary(dynamic_summary(self.rows)))

    def footer(self) -> str:
        if self.rebuilt:
            made = "rebuilt from results.jsonl, nothing run now"
        else:
            made = (f"{self.ran} run now in {self.elapsed:.1f} s, "
                    f"{self.runs - self.ran} from the log")
        lines = [f"{len(self.rows)} rows: {self.runs} runs ({made}) and {self.skipped} "
                 f"skipped; of the runs {self.errors} errors, {self.infeasible} infeasible"]
        lines += [f"wrote {p}" for p in self.files]
        lines += [f"bad instance: {problem}" for problem in self.bad_instances]
        invalid = set(self.bad_instances)
        lines += [f"error: {r['suite']}/{r['instance']} {r['solver']} seed {r['seed']}: "
                  f"{r['message']}" for r in self.rows
                  if r["status"] == "error" and r["message"] not in invalid][:20]
        return "\n".join(lines)


def finalize(rows: Sequence[Mapping[str, Any]], suites: Sequence[Suite] | None,
             options: BenchOptions, out: Path, *, ran: int, elapsed: float,
             figures: bool = True) -> BenchReport:
    """Add gaps, summarise, and write ``results.csv``, ``results.json``, ``gaps.csv``, the
    figures, ``report.html`` and ``summary.txt`` (what the bench prints). ``suites`` None:
    the report of a log alone (``--report-only``), its suites known by name only.
    ``figures`` False (an interrupted sweep, which must stop in a moment: drawing takes
    seconds): no figures, and the earlier sweep's figures in ``out/figures`` are removed so
    that none stands beside a report it does not belong to."""
    from .dynamic import dynamic_summary

    scored = add_gaps(rows)
    summary = summarise(scored, options.solvers)
    if suites is None:
        names = sorted({str(r["suite"]) for r in scored})
        suite_list = [{"name": name, "instances": len({r["instance"] for r in scored
                                                       if r["suite"] == name})}
                      for name in names]
    else:
        suite_list = [{"name": s.name, "root": str(s.root), "description": s.description,
                       "instances": len(s.instances),
                       "manifest": None if s.manifest is None else str(s.manifest)}
                      for s in suites]
    document = {
        "options": options_json(options, rebuilt=suites is None),
        "suites": suite_list,
        "summary": summary,
        "dynamic_summary": dynamic_summary(scored),
        "rows": scored,
    }
    bad = [i.problem for s in suites or () for i in s.instances if i.problem is not None]
    report = BenchReport(rows=scored, summary=summary, out=out, ran=ran, elapsed=elapsed,
                         bad_instances=bad, rebuilt=suites is None)
    drawn = render_figures(scored) if figures else {}
    texts = {"results.csv": csv_text(scored),
             "results.json": json.dumps(finite(document), indent=1) + "\n",
             "gaps.csv": csv_text(scored, GAP_COLUMNS),
             "report.html": report_html(report, options, drawn, figures_drawn=figures)}
    for name, text in texts.items():
        write_atomic(out / name, text)
    if not figures and (out / "figures").is_dir():
        for old in (out / "figures").glob("*.png"):
            if old.name == "gap-distribution.png" or old.name.endswith("-vs-targets.png"):
                old.unlink()
    for name, png in drawn.items():
        write_atomic(out / "figures" / name, png)
    kept = () if report.rebuilt else ("results.jsonl",)  # rebuilt: read, not written
    report.files = [out / name for name in (*kept, *texts, "summary.txt")]
    report.files += [out / "figures" / name for name in drawn]
    # Last, so that it holds exactly what the bench prints, the list of files included.
    write_atomic(out / "summary.txt", report.summary_text() + "\n" + report.footer() + "\n")
    return report


# ---------------------------------------------------------------------------- report.html

_STYLE = """body{font-family:system-ui,sans-serif;margin:2em;color:#222}
table{border-collapse:collapse;margin:1em 0;font-size:90%}
th,td{border:1px solid #ccc;padding:2px 6px;text-align:right}
th{background:#f0f0f0}td.l,th.l{text-align:left}
td.optimal{background:#e6f4e6}td.bound{background:#fff6dd}td.bad{background:#fbe3e3}
td.none{color:#888}img{max-width:100%;display:block;margin:1em 0}
caption{text-align:left;font-weight:bold;padding:4px 0}"""


def _cell(value: Any, css: str = "") -> str:
    klass = f' class="{css}"' if css else ""
    return f"<td{klass}>{html.escape(str(value))}</td>"


def _plan_text(row: Mapping[str, Any]) -> str:
    coalitions = row.get("coalitions") or {}
    return "; ".join(f"{t}: {'+'.join(members)}" for t, members in coalitions.items())


def _gap_cell(row: Mapping[str, Any] | None) -> str:
    if row is None:
        return _cell("", "none")
    tip = (f"status {row['status']}; utility {_fmt(row['utility'], '.4g')}; runtime "
           f"{_fmt(row['runtime'], '.2f')} s")
    plan = _plan_text(row)
    if plan:
        tip += f"; coalitions {plan}"
    if row.get("message"):
        tip += f"; {row['message']}"
    if row.get("gap") is not None:
        text, css = _fmt(row["gap"], ".2%"), row["gap_kind"]
        if row["gap_kind"] == "bound":
            text = "≤ " + text
    elif row["status"] in ("error", "infeasible"):
        text, css = row["status"], "bad"
    elif row["status"] == "skipped":
        text, css = "skipped", "none"
    else:
        text, css = f"{_fmt(row['utility'], '.4g')} (no bound)", ""
    klass = f' class="{css}"' if css else ""
    return f'<td{klass} title="{html.escape(tip)}">{html.escape(text)}</td>'


def _summary_table(summary: Sequence[Mapping[str, Any]]) -> str:
    head = ("suite", "size", "estimator", "planner", "solver", "runs", "feasible", "optimal",
            "infeasible", "errors", "skipped", "gap mean", "gap median", "gap max", "gap kind",
            "best", "utility mean", "mission time mean (s)", "runtime mean (s)")
    lines = ["<table><caption>Summary per suite and size</caption><tr>"
             + "".join(f"<th>{h}</th>" for h in head) + "</tr>"]
    for s in summary:
        values = [s["suite"], s["size"], s["estimator"], s["planner"], s["solver"], s["runs"],
                  s["feasible"], s["optimal"], s["infeasible"], s["errors"], s["skipped"],
                  _fmt(s["gap_mean"], ".2%"), _fmt(s["gap_median"], ".2%"),
                  _fmt(s["gap_max"], ".2%"), s["gap_kind"] or "-", f"{s['best']}/{s['runs']}",
                  _fmt(s["utility_mean"], ".2f"), _fmt(s["mission_time_mean"], ".1f"),
                  _fmt(s["runtime_mean"], ".2f")]
        lines.append("<tr>" + "".join(_cell(v, "l" if c < 5 else "")
                                      for c, v in enumerate(values)) + "</tr>")
    return "\n".join([*lines, "</table>"])


def _gap_table(rows: Sequence[Mapping[str, Any]], solvers: Sequence[str]) -> str:
    groups: dict[GroupKey, dict[str, Mapping[str, Any]]] = defaultdict(dict)
    for row in rows:
        groups[group_key(row)][row["solver"]] = row
    present = {r["solver"] for r in rows}
    order = [s for s in solvers if s in present] + sorted(present - set(solvers))
    lines = ["<table><caption>Gap per instance (hover a cell for utility, runtime, status "
             "and the plan's coalitions; ≤ marks a bound gap)</caption><tr>"
             + "".join(f'<th class="l">{h}</th>' for h in ("suite", "instance", "size",
                                                          "estimator/planner", "seed"))
             + "<th>bound</th>" + "".join(f"<th>{html.escape(s)}</th>" for s in order)
             + "</tr>"]
    for key in sorted(groups):
        members = groups[key]
        first = next(iter(members.values()))
        bound = first.get("bound")
        lines.append("<tr>" + _cell(key[0], "l") + _cell(key[1], "l")
                     + _cell(f"{first['n_uavs']}x{first['n_targets']}", "l")
                     + _cell(f"{key[2]}/{key[3]}", "l") + _cell(key[4], "l")
                     + _cell(_fmt(bound, ".6g") + ("" if bound is None else
                                                   f" ({first.get('bound_solver')})"))
                     + "".join(_gap_cell(members.get(s))
                                                           for s in order) + "</tr>")
    return "\n".join([*lines, "</table>"])


def report_html(report: BenchReport, options: BenchOptions, figures: Mapping[str, bytes],
                figures_drawn: bool = True) -> str:
    """One self-contained page: the summary per suite and size, the gap of every run per
    instance, the bad instances and errors, and the figures embedded as base64 PNG (or, when
    not drawn, how to draw them)."""
    rows = report.rows
    seeds = f"{options.seeds} seed(s)" + ("" if report.rebuilt else
                                          f" from root seed {options.root_seed}")
    opts = (f"solvers {', '.join(options.solvers)}; estimator {options.estimator}; planner "
            f"{options.planner}; {seeds}; time limit {options.time_limit:g} s per run")
    if report.rebuilt:
        opts = f"rebuilt from {report.out / 'results.jsonl'} (nothing run): {opts}"
    by = bound_solvers(rows)
    source = (f"here given by {' and '.join(by)}; the bound column names the method per "
              "instance" if by else "no run here certified one")
    counts = report.footer().splitlines()[0]
    parts = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
             "<title>missionopt bench report</title>", f"<style>{_STYLE}</style></head><body>",
             "<h1>missionopt bench report</h1>", f"<p>{html.escape(opts)}</p>",
             f"<p>{html.escape(counts)}</p>",
             "<p>gap = (bound - utility) / |bound| against the lowest bound certified on "
             f"the instance ({html.escape(source)}); green: proven gap (a run proved the "
             "optimum); yellow: bound gap (the exact methods stopped before proving it; the "
             "true gap is at most this); red: infeasible or errored runs, which have no gap "
             "and are never averaged.</p>",
             _summary_table(report.summary), _gap_table(rows, options.solvers)]
    problems = [*(f"bad instance: {p}" for p in report.bad_instances),
                *(f"{r['suite']}/{r['instance']} {r['solver']} seed {r['seed']}: {r['message']}"
                  for r in rows if r["status"] == "error"
                  and r["message"] not in set(report.bad_instances))]
    if problems:
        parts.append("<h2>Errors</h2><ul>" + "".join(f"<li>{html.escape(p)}</li>"
                                                     for p in problems) + "</ul>")
    if not figures_drawn:
        parts.append("<h2>Figures</h2><p>Not drawn: the sweep was interrupted. "
                     f"<code>missionopt bench --report-only --out {html.escape(str(report.out))}"
                     "</code> draws them from the rows in results.jsonl.</p>")
    elif figures:
        parts.append("<h2>Figures</h2>")
    for name, png in figures.items():
        data = base64.b64encode(png).decode("ascii")
        parts.append(f'<img alt="{html.escape(name)}" src="data:image/png;base64,{data}">')
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def options_json(options: BenchOptions, rebuilt: bool = False) -> dict[str, Any]:
    """The sweep's options; ``rebuilt``: only those a log's rows show, and where from."""
    data = asdict(options)
    data["options"] = {k: dict(v) for k, v in options.options.items()}
    if rebuilt:
        data = {k: data[k] for k in ("solvers", "estimator", "planner", "seeds", "time_limit",
                                     "out")}
        data["rebuilt_from"] = Path(options.out) / "results.jsonl"
    return {k: (str(v) if isinstance(v, Path) else list(v) if isinstance(v, tuple) else v)
            for k, v in data.items()}
