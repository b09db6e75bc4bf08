"""Command-line interface: argument parsing and printing only; the work is in the Python API.

Exit status: 0 success, 1 internal error (for bench: a run that errored), 2 bad input,
3 infeasible mission.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, NoReturn

from . import __version__
from .compile_notice import announce_compiling
from .faults import SolverFault
from .interrupts import Terminated, handled
from .results import status_word
from .scenario import ScenarioError, load_scenario

EXIT_OK, EXIT_INTERNAL, EXIT_INPUT, EXIT_INFEASIBLE = 0, 1, 2, 3


EXIT_INTERRUPTED, EXIT_TERMINATED = 130, 143  # the shell's 128 + SIGINT / SIGTERM


class UsageError(Exception):
    """Bad input that is not a scenario file (a flag value, a result file, a size limit)."""


@contextmanager
def _writing(path: str | os.PathLike[str]) -> Iterator[None]:
    """An output that cannot be written (no space, read-only file system) is bad input."""
    try:
        yield
    except OSError as exc:
        raise UsageError(f"{path}: cannot write ({exc.strerror or exc})") from None


def _same_file(a: str, b: str) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist (yet)
        return Path(a).resolve() == Path(b).resolve()


def _distinct_files(inputs: dict[str, str | None], outputs: dict[str, str | None]) -> None:
    """Refuse, before any work, an output that would overwrite an input or another output."""
    given_outputs = [(flag, path) for flag, path in outputs.items() if path]
    for n, (flag, path) in enumerate(given_outputs):
        for name, source in inputs.items():
            if source and _same_file(path, source):
                raise UsageError(f"{path}: {flag} would overwrite the {name.lstrip('-')} file "
                                 "it reads; choose another output path")
        for other_flag, other in given_outputs[:n]:
            if _same_file(path, other):
                raise UsageError(f"{path}: {flag} and {other_flag} name the same file; "
                                 "choose two paths")


@contextmanager
def _solve_errors(source: str) -> Iterator[None]:
    """A solve that cannot start: bad geometry names the scenario's field, the rest (an
    unknown method, a size limit) is a usage error. A size limit only the allocator can
    count (brute force's joint plans), like an option value the solver refuses, is raised
    mid-solve, and is bad input all the same."""
    from .allocation import UnsupportedModel
    from .limits import SizeLimitError
    from .pipeline import ScenarioGeometryError, SolveInputError
    from .registry import OptionValueError

    try:
        yield
    except ScenarioGeometryError as exc:
        raise ScenarioError(source, exc.field, exc.problem) from None
    except (SolveInputError, SizeLimitError, OptionValueError, UnsupportedModel) as exc:
        raise UsageError(str(exc)) from None


def _cmd_validate(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    have, need = scenario.total_resources(), scenario.total_requirement()
    print(f"{args.scenario}: valid scenario {scenario.name!r}")
    print(f"  {len(scenario.uavs)} UAVs, {len(scenario.targets)} targets, "
          f"{len(scenario.obstacles)} obstacles, region {list(scenario.region)}"
          + (f", {len(scenario.events)} events" if scenario.events else ""))
    if scenario.geo is not None:
        from .geo import describe_frame

        print("\n".join(describe_frame(scenario)))
    print("  resource type   carried   required")
    for k, (h, n) in enumerate(zip(have, need, strict=True)):
        flag = "  SHORT" if h < n else ""
        print(f"  {k:>13}   {h:>7}   {n:>8}{flag}")
    if (have < need).any():
        consequence = ("the mission is infeasible (serve_all = true)"
                       if scenario.params.serve_all else
                       "some targets will stay unserved (serve_all = false)")
        print(f"  warning: total resources fall short of the total requirement: {consequence}")
    return EXIT_OK


def _cmd_show(args: argparse.Namespace) -> int:
    from .plot import save_figure, scenario_figure

    _distinct_files({"scenario": args.scenario}, {"--out": args.out})
    scenario = load_scenario(args.scenario)
    with _writing(args.out):
        save_figure(scenario_figure(scenario), args.out)
    print(f"wrote {args.out}")
    return EXIT_OK


def _cmd_versions(args: argparse.Namespace) -> int:
    import importlib.metadata as md
    import platform

    print(f"missionopt {__version__}")
    print(f"python {platform.python_version()} ({platform.platform()})")
    for package in ("numpy", "numba", "scipy", "shapely", "networkx", "pyomo", "highspy",
                    "casadi", "cvxpy", "matplotlib", "pyproj", "simplekml", "dask",
                    "distributed"):
        try:
            print(f"{package} {md.version(package)}")
        except md.PackageNotFoundError:
            print(f"{package} not installed")
    return EXIT_OK


def _kernels_for_a_command() -> None:
    """A command's numerical kernels: on a cold numba cache, their numpy twin while they compile
    in the background (unless $MISSIONOPT_COLD_START says otherwise), and a line when numba
    compiles in this process."""
    from .geometry.kernel_cache import COLD_START_ENV, mode

    os.environ.setdefault(COLD_START_ENV, "twin")
    try:
        mode()
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    announce_compiling()


def _cmd_solve(args: argparse.Namespace) -> int:
    from .pipeline import (
        SolveOptions,
        plan,
        summary_text,
    )

    _distinct_files({"scenario": args.scenario}, {"--json": args.json, "--plot": args.plot})
    scenario = load_scenario(args.scenario)
    _load_plugins(args.plugin)
    _kernels_for_a_command()
    stages = {"allocator": args.allocator, "estimator": args.estimator,
              "planner": args.planner}
    given = _solve_option_values(args.option, stages)
    if scenario.events:
        print(f"missionopt: warning: {args.scenario}: events: {len(scenario.events)} [[events]] "
              "ignored by solve (missionopt simulate flies them)", file=sys.stderr)
    options = SolveOptions(estimator=args.estimator, allocator=args.allocator,
                           planner=args.planner, seed=args.seed, time_limit=args.time_limit,
                           follow=args.follow, jobs=args.jobs,
                           allocator_options=given["allocator"],
                           estimator_options=given["estimator"],
                           planner_options=given["planner"])
    with _solve_errors(args.scenario):
        mission = plan(scenario, options)
    print(summary_text(mission, trace=args.trace))

    def figure() -> Any:
        from .plot import mission_figure

        return mission_figure(mission.to_json(), scenario)

    _write_outputs(args.json, mission.write_json, args.plot, figure)
    return EXIT_OK if mission.feasible else EXIT_INFEASIBLE


def _write_outputs(json_path: str | None, write_json: Callable[[str], Any],
                   plot_path: str | None, figure: Callable[[], Any]) -> None:
    """The result JSON and figure a command was asked for, each reported as written."""
    if json_path:
        with _writing(json_path):
            write_json(json_path)
        print(f"wrote {json_path}")
    if plot_path:
        from .plot import save_figure

        with _writing(plot_path):
            save_figure(figure(), plot_path)
        print(f"wrote {plot_path}")


def _cmd_export(args: argparse.Namespace) -> int:
    from .pipeline import ExportTimeLimit, SolveOptions, export_milp

    _distinct_files({"scenario": args.scenario}, {"--out": args.out})
    scenario = load_scenario(args.scenario)
    _kernels_for_a_command()
    options = SolveOptions(estimator=args.estimator, seed=args.seed,
                           time_limit=args.time_limit, jobs=args.jobs)
    try:
        with _solve_errors(args.scenario), _writing(args.out):
            result = export_milp(scenario, args.out, args.format, options)
    except ExportTimeLimit as exc:  # no file: not a success, and not bad input
        print(f"missionopt: export: time limit: {exc}", file=sys.stderr)
        return EXIT_INTERNAL
    utility, bound = result.info.get("utility"), result.bound
    status = status_word(result.termination, result.solution_status)
    print(f"wrote {args.out} ({args.format}, maximise): {status} after "
          f"{result.info['iterations']} refinement solves, "
          f"plan J = {'none' if utility is None else f'{utility:.6f}'}, "
          f"bound = {'none' if bound is None else f'{bound:.6f}'}")
    return EXIT_OK


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .dynamic import FlightError, simulate_mission
    from .dynamic import summary_text as flight_summary
    from .pipeline import SolveOptions, summary_text

    _distinct_files({"scenario": args.scenario}, {"--json": args.json, "--plot": args.plot,
                                                  "--animate": args.animate})
    scenario = load_scenario(args.scenario)
    _load_plugins(args.plugin)
    _kernels_for_a_command()
    given = _solve_option_values(args.option, {"allocator": args.allocator,
                                               "estimator": args.estimator,
                                               "planner": args.planner})
    options = SolveOptions(estimator=args.estimator, allocator=args.allocator,
                           planner=args.planner, seed=args.seed, time_limit=args.time_limit,
                           jobs=args.jobs, allocator_options=given["allocator"],
                           estimator_options=given["estimator"],
                           planner_options=given["planner"])
    with _solve_errors(args.scenario):
        try:
            result = simulate_mission(scenario, options, tracking=args.tracking,
                                      clairvoyant=not args.no_clairvoyant)
        except FlightError as exc:
            _flight_stopped(args, exc)
    print(summary_text(result.initial))
    print(flight_summary(result))
    doc = result.to_json()

    def figure() -> Any:
        from .dynamic.animate import flight_figure

        return flight_figure(doc, scenario)

    _write_outputs(args.json, result.write_json, args.plot, figure)
    if args.animate:
        from .dynamic.animate import animate

        with _writing(args.animate):
            frames = animate(doc, scenario, args.animate, frames=args.frames, progress=True)
        print(f"wrote {args.animate} ({frames} frames)")
    return EXIT_OK if result.initial.feasible else EXIT_INFEASIBLE


def _flight_stopped(args: argparse.Namespace, exc: Any) -> NoReturn:
    """A replan failed mid-flight: the flight so far goes to --json, and the error names the
    file and the (first) event of that time as written in it."""
    from .scenario.io import event_index

    if args.json and exc.partial is not None:
        with _writing(args.json):
            exc.partial.write_json(args.json)
        print(f"wrote {args.json} (the flight until t = {exc.t:g} s)")
    k = event_index(args.scenario, exc.events[0])
    raise ScenarioError(args.scenario, "events" if k is None else f"events[{k}]",
                        exc.problem) from None


def _load_plugins(modules: Sequence[str]) -> None:
    from .registry import load_plugin

    for module in modules:
        try:
            load_plugin(module)
        except ValueError as exc:
            raise UsageError(f"--plugin {module}: {exc}") from None


def _cmd_solvers(args: argparse.Namespace) -> int:
    from .registry import NO_PLANNER, REGISTRIES

    _load_plugins(args.plugin)
    if not args.names:
        for kind, registry in REGISTRIES.items():
            print(f"{kind}s:")
            for name in registry.names():
                try:
                    doc = registry.get(name).doc
                except ValueError as exc:  # a broken plugin: listed, not in the way
                    doc = f"(cannot be loaded: {exc})"
                print(f"  {name:<17} {doc}")
        print(f"  {NO_PLANNER:<17} score on the estimated legs, plan no paths")
        return EXIT_OK
    for name in args.names:
        found = [entry for registry in REGISTRIES.values() if name in registry.names()
                 for entry in [_registration(registry.kind, name)]]
        if not found:
            known = "; ".join(f"{kind}s: {', '.join(r.names())}" for kind, r in REGISTRIES.items())
            raise UsageError(f"unknown solver {name!r} ({known})")
        for entry in found:
            print("\n".join(_described(entry)))
    return EXIT_OK


def _described(entry: Any) -> list[str]:
    """A registration as ``missionopt solvers NAME`` shows it: its doc, capabilities and the
    options of its schema, one line each."""
    lines = [f"{entry.kind} {entry.name}: {entry.doc}"]
    if entry.hook is not None:
        lines.append("  round hook: " + ("every round" if entry.hook.every_round
                                         else "part of its work")
                     + (", legs on demand" if entry.hook.legs_on_demand else ""))
    if entry.fallback is not None:
        lines.append(f"  fallback: {entry.fallback}")
    if entry.backup is not None:
        lines.append(f"  backup: {entry.backup}")
    lines.extend(f"  limit: {limit.what} at most {limit.limit:,}" for limit in entry.limits)
    if entry.options is None:
        lines.append("  options: undeclared (passed through unchecked)")
    elif not entry.options:
        lines.append("  options: none")
    else:
        lines.append(f"  options (--option {entry.name}.KEY=VALUE):")
        lines.extend(f"    {option.help_line()}" for option in entry.options)
    return lines


def _split_option(item: str) -> tuple[str, str]:
    key, sep, text = item.partition("=")
    if not sep or not key.strip():
        raise UsageError(f"--option {item!r}: expected key=value")
    return key.strip(), text


def _registration(kind: str, name: str) -> Any:
    from .registry import REGISTRIES

    try:
        return REGISTRIES[kind].get(name)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _solve_option_values(items: Sequence[str], stages: dict[str, str]
                         ) -> dict[str, dict[str, Any]]:
    """``--option key=value`` for the allocator, ``--option NAME.key=value`` for the stage
    whose solver is NAME (allocator, estimator or planner), typed by its options schema."""
    from .registry import NO_PLANNER

    values: dict[str, dict[str, Any]] = {kind: {} for kind in stages}
    for item in items:
        key, text = _split_option(item)
        kind = "allocator"
        prefix, dot, rest = key.partition(".")
        for stage, name in stages.items():
            if dot and prefix == name and name != NO_PLANNER:
                kind, key = stage, rest
                break
        try:
            values[kind][key] = _registration(kind, stages[kind]).parse_option(key, text)
        except ValueError as exc:
            raise UsageError(f"--option {item}: {exc}") from None
    return values


def _bench_option_values(items: Sequence[str], solvers: Sequence[str]
                         ) -> dict[str, dict[str, Any]]:
    """``--option SOLVER.key=value`` for one solver; ``--option key=value`` for every listed
    solver whose options schema has ``key`` (or, when none has, those declaring no schema)."""
    from .bench.runner import loadable_allocators

    if tuple(solvers) == ("all",):  # --solvers all: every allocator that loads (bench warns)
        solvers = list(loadable_allocators(warn=False)) if items else []
    values: dict[str, dict[str, Any]] = {}
    for item in items:
        key, text = _split_option(item)
        prefix, dot, rest = key.partition(".")
        if dot and prefix in solvers:
            targets, key = [prefix], rest
        else:
            entries = [_registration("allocator", s) for s in solvers]
            targets = [e.name for e in entries if e.option(key) is not None] or [
                e.name for e in entries if e.options is None]
            if not targets:
                raise UsageError(f"--option {item}: no solver in --solvers has an option "
                                 f"{key!r}")
        for solver in targets:
            try:
                values.setdefault(solver, {})[key] = _registration(
                    "allocator", solver).parse_option(key, text)
            except ValueError as exc:
                raise UsageError(f"--option {item}: {exc}") from None
    return values


def _cmd_plot(args: argparse.Namespace) -> int:
    from .pipeline.result import check_matches, read_result
    from .plot import mission_figure, save_figure

    _distinct_files({"result": args.result, "--scenario": args.scenario}, {"--out": args.out})
    result, embedded = read_result(args.result)
    scenario = load_scenario(args.scenario) if args.scenario else embedded
    if scenario is not None:
        check_matches(result, scenario, args.result)
    with _writing(args.out):
        save_figure(mission_figure(result, scenario), args.out)
    print(f"wrote {args.out}")
    return EXIT_OK


def _cmd_follow(args: argparse.Namespace) -> int:
    from .follow import follow_result, follow_summary
    from .pipeline.result import check_matches, read_result

    _distinct_files({"result": args.result, "--scenario": args.scenario}, {"--json": args.json})
    result, embedded = read_result(args.result)
    scenario = load_scenario(args.scenario) if args.scenario else embedded
    if scenario is None:
        raise UsageError(f"{args.result}: scenario: no embedded scenario; pass --scenario")
    check_matches(result, scenario, args.result)
    _kernels_for_a_command()
    report = follow_result(result, scenario, controller=args.controller, source=args.result,
                           jobs=args.jobs)
    print(follow_summary(report))
    if args.json:
        from .scenario import write_atomic

        result = {**result, "tracks": report.tracks_json(), "following": report.summary_json()}
        with _writing(args.json):
            write_atomic(args.json, json.dumps(result, indent=1) + "\n")
        print(f"wrote {args.json}")
    return EXIT_OK


def _cmd_check(args: argparse.Namespace) -> int:
    from .pipeline.check import PlanError, check_plan
    from .scenario.io import parse_document, read_input

    _distinct_files({"scenario": args.scenario, "plan": args.plan}, {"--json": args.json})
    scenario = load_scenario(args.scenario)
    document = parse_document(read_input(args.plan), args.plan, "json")
    _kernels_for_a_command()
    try:
        with _solve_errors(args.scenario):
            verdict = check_plan(scenario, document, args.estimator)
    except PlanError as exc:
        raise ScenarioError(args.plan, exc.field, exc.problem) from None
    ev, problem = verdict.evaluation, verdict.problem
    print(f"{args.plan}: plan checked against {args.scenario} on {verdict.estimator} legs")
    print(f"utility (Eq. 6): {'none (infeasible)' if ev.utility is None else f'{ev.utility:.6g}'}"
          + ("" if ev.objective is None or ev.feasible else f", objective {ev.objective:.6g}"))
    if ev.mission_time is not None:
        print(f"mission time: {ev.mission_time:.2f} s")
    for target, t in ev.arrival_times_by_id(problem).items():
        print(f"  {target}: arrives at {t:.2f} s")
    for violation in ev.violations:
        print(f"violation: {violation}")
    print("feasible" if ev.feasible else f"infeasible: {len(ev.violations)} violation(s)")
    if args.json:
        from .scenario import write_atomic

        with _writing(args.json):
            write_atomic(args.json, json.dumps(verdict.to_json(), indent=1) + "\n")
        print(f"wrote {args.json}")
    return EXIT_OK if ev.feasible else EXIT_INFEASIBLE


def _cmd_waypoints(args: argparse.Namespace) -> int:
    from .pipeline.result import check_matches, read_result
    from .waypoints import build_mission, check_mission, check_summary, write_mission
    from .waypoints.output import planned_files

    result, scenario = read_result(args.result)
    if scenario is None:
        raise UsageError(f"{args.result}: scenario: no embedded scenario (a result of "
                         "missionopt solve --json embeds it)")
    check_matches(result, scenario, args.result)
    flying = [u.id for u in scenario.uavs
              if ((result.get("paths") or {}).get(u.id) or {}).get("legs")]
    try:
        files = planned_files(args.format, args.out, flying)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    for path in files:
        _distinct_files({"result": args.result}, {"--out": str(path)})
    _kernels_for_a_command()
    mission = build_mission(result, scenario, args.result, args.tolerance, args.origin)
    with _writing(args.out):
        written = write_mission(mission, args.format, args.out)
    for uav in mission.uavs:
        print(f"{uav.uav}: {len(uav.latlon)} waypoints at {uav.altitude:g} m, "
              f"{uav.speed:g} m/s, within {args.tolerance:g} m of the planned path")
    for uav_id in mission.idle:
        print(f"{uav_id}: no path (stays at base), no waypoints")
    for path in written:
        print(f"wrote {path}")
    if not args.check:
        return EXIT_OK
    report = check_mission(mission)
    print(check_summary(report))
    return EXIT_OK if report.passed else EXIT_INFEASIBLE


def _latlon_flag(text: str) -> tuple[float, float]:
    """An argparse type: LAT,LON in degrees."""
    parts = text.split(",")
    try:
        lat, lon = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"want LAT,LON in degrees, got {text!r}") from None
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise argparse.ArgumentTypeError(f"latitude must lie in [-90, 90] and longitude in "
                                         f"[-180, 180], got {text!r}")
    return lat, lon


def _cmd_generate(args: argparse.Namespace) -> int:
    from .bench import generate_suite
    from .bench.generate import DEFAULT_EVENT_KINDS

    try:
        with _writing(args.out):
            written = generate_suite(args.out, uavs=args.uavs, targets=args.targets,
                                     count=args.count, seed=args.seed,
                                     obstacles=args.obstacles, coalitions=args.coalitions,
                                     events=args.events, constraints=args.constraints,
                                     event_kinds=DEFAULT_EVENT_KINDS
                                     if args.event_kinds is None else
                                     tuple(k.strip() for k in args.event_kinds.split(",")
                                           if k.strip()))
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    print(f"wrote {len(written)} scenarios to {args.out}")
    return EXIT_OK


def _cmd_bench(args: argparse.Namespace) -> int:
    from .bench import BenchOptions, run_bench
    from .bench.runner import DEFAULT_SOLVERS, SweepPlan, report_only, usable_cores

    if args.report_only:
        try:
            report = report_only(args.out)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        print(report.summary_text())
        print(report.footer())
        return EXIT_OK
    if args.instances is None:
        raise UsageError("bench: --instances is required (unless --report-only)")
    _load_plugins(args.plugin)
    solvers = DEFAULT_SOLVERS if args.solvers is None else tuple(
        s.strip() for s in args.solvers.split(",") if s.strip())
    try:
        options = BenchOptions(
            instances=Path(args.instances), solvers=solvers,
            estimator=args.estimator, planner=args.planner, seeds=args.seeds,
            jobs=usable_cores() if args.jobs == "auto" else args.jobs,
            scheduler=args.scheduler, time_limit=args.time_limit,
            out=Path(args.out), resume=args.resume, root_seed=args.seed,
            progress=not args.no_progress, plugins=tuple(args.plugin),
            options=_bench_option_values(args.option, solvers))
        plan: SweepPlan | None = None
        finished = errors = 0

        def start(sweep: SweepPlan) -> None:
            nonlocal plan
            plan = sweep
            print(sweep.line(), flush=True)

        def count(row: dict[str, Any]) -> None:
            nonlocal finished, errors
            if plan is not None and (row["suite"], row["instance"], row["solver"], row["seed"],
                                     row["estimator"], row["planner"]) not in plan.settled:
                finished += 1
                errors += row["status"] == "error"

        report = run_bench(options, on_row=count, on_plan=start)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    except (KeyboardInterrupt, Terminated) as exc:
        what = "interrupted" if isinstance(exc, KeyboardInterrupt) else "terminated"
        out = Path(args.out)
        total = "" if plan is None else f" of {plan.runs}"
        failed = f" ({errors} errors, which --resume runs again)" if errors else ""
        print(f"missionopt: {what}: {finished}{total} runs finished now{failed}, written to "
              f"{out / 'results.jsonl'}; the report of every row there is in "
              f"{out / 'report.html'} (--report-only adds the figures); --resume runs the rest",
              file=sys.stderr)
        return EXIT_INTERRUPTED if isinstance(exc, KeyboardInterrupt) else EXIT_TERMINATED
    print(report.summary_text())
    print(report.footer())
    if report.bad_instances:
        return EXIT_INPUT
    return EXIT_INTERNAL if report.errors else EXIT_OK


def _bounded(kind: type, minimum: float, strict: bool) -> Callable[[str], Any]:
    """An argparse type: a number of ``kind`` above (``strict``) or at least ``minimum``."""
    noun = "a whole number" if kind is int else "a number"

    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not {noun}: {text!r}") from None
        if kind is float and not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be a finite number: {text!r}")
        if value < minimum or (strict and value == minimum):
            relation = ">" if strict else ">="
            raise argparse.ArgumentTypeError(f"must be {relation} {minimum:g}: {text!r}")
        return value

    return parse


def _output_file(text: str) -> str:
    """An argparse type: a file that can be written (missing or a regular file, in a folder
    that exists or can be made)."""
    from .outputs import OutputPathError, check_file

    try:
        check_file(text)
    except OutputPathError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _figure_file(text: str) -> str:
    """An argparse type: a writable figure file whose suffix names a format matplotlib writes."""
    from matplotlib.backend_bases import FigureCanvasBase

    fmt = Path(text).suffix.lstrip(".").lower() or "png"  # as save_figure reads it
    if fmt not in FigureCanvasBase.get_supported_filetypes():
        raise argparse.ArgumentTypeError(f"{text}: unknown figure format {fmt!r} "
                                         "(use .png, .pdf or .svg)")
    return _output_file(text)


def _gif_file(text: str) -> str:
    """An argparse type: a writable ``.gif`` file."""
    if Path(text).suffix.lower() != ".gif":
        raise argparse.ArgumentTypeError(f"{text}: the animation is written as .gif")
    return _output_file(text)


# dynamic.animate.MAX_FRAMES, not imported: the parser must not load matplotlib.
_MAX_FRAMES = 300


def _frames(text: str) -> int:
    """An argparse type: a number of animation frames, 1 to ``_MAX_FRAMES``."""
    value = int(_positive_int(text))
    if value > _MAX_FRAMES:
        raise argparse.ArgumentTypeError(f"at most {_MAX_FRAMES} frames (each is held in "
                                         f"memory until the GIF is written): {text!r}")
    return value


def _jobs(text: str) -> int | str:
    """An argparse type: a number of worker processes, or ``auto``."""
    if text.strip().lower() == "auto":
        return "auto"
    try:
        return int(_positive_int(text))
    except argparse.ArgumentTypeError as exc:
        raise argparse.ArgumentTypeError(f"{exc} (a whole number >= 1, or auto)") from None


def _output_folder(text: str) -> str:
    """An argparse type: a folder that exists or can be made, and be written in."""
    from .outputs import OutputPathError, check_folder

    try:
        check_folder(text)
    except OutputPathError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


class _HelpFormatter(argparse.HelpFormatter):
    """``--help`` shows every flag's default: appended as ``(default: VALUE)`` unless the help
    text already states it; flags that are off or absent unless given show none."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if (not action.option_strings or "default" in text
                or action.default is None or action.default is False
                or action.default == [] or action.default == argparse.SUPPRESS):
            return text
        return f"{text} (default: %(default)s)".lstrip()


class _Parser(argparse.ArgumentParser):
    """Flag errors in one line (argparse prints the whole usage block before them)."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


_positive_float = _bounded(float, 0.0, strict=True)
_positive_int = _bounded(int, 1, strict=False)
_nonnegative_int = _bounded(int, 0, strict=False)


def _names_help(kind: str, no_planner: bool = False) -> str:
    """A solver flag's help: the built-in names (read off the registry without importing a
    solver module, so the parser stays fast), ``none`` where no planner is allowed, and where
    their options are described."""
    from .registry import NO_PLANNER, REGISTRIES

    names = [*REGISTRIES[kind].builtin, *([NO_PLANNER] if no_planner else [])]
    return (f"{', '.join(names)}, or a plugin's (missionopt solvers NAME describes one and "
            "its options)")


def _solver_flags(p: argparse.ArgumentParser, defaults: Any, no_planner: bool) -> None:
    """--estimator, --allocator and --planner with ``defaults``' solvers (``no_planner``:
    the planner's help lists ``none``)."""
    p.add_argument("--estimator", default=defaults.estimator,
                   help=f"leg-length estimator: {_names_help('estimator')}")
    p.add_argument("--allocator", default=defaults.allocator,
                   help=f"allocator: {_names_help('allocator')}")
    p.add_argument("--planner", default=defaults.planner,
                   help=f"coalition path planner: "
                        f"{_names_help('planner', no_planner=no_planner)}")


def build_parser() -> argparse.ArgumentParser:
    from .pipeline.options import SolveOptions

    defaults = SolveOptions()
    parser = _Parser(
        prog="missionopt",
        description="Multi-UAV coalition mission planning: estimate, allocate, plan, evaluate.")
    parser.add_argument("--version", action="version", version=f"missionopt {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name: str, handler: Callable[[argparse.Namespace], int],
                help_text: str) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_text, description=help_text,
                           formatter_class=_HelpFormatter)
        p.set_defaults(handler=handler)
        return p

    p = command("validate", _cmd_validate, "check a scenario file and summarise it")
    p.add_argument("scenario")

    p = command("show", _cmd_show, "draw a scenario: region, obstacles, UAV poses, targets")
    p.add_argument("scenario")
    p.add_argument("--out", required=True, type=_figure_file,
                   help="figure file (.png, .pdf, .svg)")

    command("versions", _cmd_versions, "print versions of missionopt and its solvers")

    p = command("solvers", _cmd_solvers,
                "list the registered solvers, or describe the ones named: capabilities and "
                "options")
    p.add_argument("names", nargs="*", metavar="NAME")
    p.add_argument("--plugin", action="append", default=[], metavar="MODULE",
                   help="import MODULE (on the Python path) first, so that it registers its "
                        "solvers (repeatable; entry-point plugins need no flag)")

    p = command("solve", _cmd_solve, "plan a mission: estimate, allocate, plan, evaluate")
    p.add_argument("scenario")
    _solver_flags(p, defaults, no_planner=True)
    p.add_argument("--seed", type=_nonnegative_int, default=0,
                   help="seed of the estimator, allocator and planner")
    p.add_argument("--time-limit", type=_positive_float, default=None,
                   help="wall-time budget in seconds for the whole solve, split between the "
                        "stages as docs/user-guide.md says, a hard deadline for every stage "
                        "(default: none)")
    p.add_argument("--json", metavar="OUT", type=_output_file, help="write the result as JSON")
    p.add_argument("--plot", metavar="OUT.png", type=_figure_file,
                   help="write the mission figure")
    p.add_argument("--trace", action="store_true", help="print every negotiation round")
    p.add_argument("--follow", action="store_true",
                   help="simulate NMPC path following and add the tracks")
    p.add_argument("--jobs", type=_positive_int, default=1,
                   help="worker processes for the leg table (same result for any number)")
    _plugin_flags(p, "--option key=value sets an allocator option, --option NAME.key=value "
                     "one of the estimator or planner named NAME")

    p = command("check", _cmd_check,
                "evaluate a plan made elsewhere against a scenario's full model")
    p.add_argument("scenario")
    p.add_argument("plan", metavar="PLAN.json",
                   help="a result JSON, or any JSON with coalitions and sequences "
                        "(consumption optional)")
    p.add_argument("--estimator", default=None,
                   help="leg-length estimator the plan is scored on (default: the result's "
                        "own estimator, else straight)")
    p.add_argument("--json", metavar="OUT", type=_output_file,
                   help="write the verdict as JSON")

    p = command("export", _cmd_export,
                "write the allocation MILP as the exact method solves it (LP or MPS file)")
    p.add_argument("scenario")
    p.add_argument("--format", required=True, choices=["lp", "mps"])
    p.add_argument("--out", required=True, type=_output_file, help="model file to write")
    p.add_argument("--estimator", default=defaults.estimator,
                   help="leg-length estimator, as for solve")
    p.add_argument("--seed", type=_nonnegative_int, default=0,
                   help="seed of the estimator and HiGHS, as for solve")
    p.add_argument("--time-limit", type=_positive_float, default=60.0,
                   help="wall-time budget in seconds for the leg estimates, the MILP's "
                        "breakpoint refinement and writing the model; a model that cannot be "
                        "written by then is not written (exit 1)")
    p.add_argument("--jobs", type=_positive_int, default=1,
                   help="worker processes for the leg table")

    p = command("simulate", _cmd_simulate,
                "fly a mission with its [[events]], replanning at each (docs/dynamic.md)")
    p.add_argument("scenario")
    _solver_flags(p, defaults, no_planner=False)
    p.add_argument("--seed", type=_nonnegative_int, default=0,
                   help="seed of the estimator, allocator and planner")
    p.add_argument("--tracking", default="replay", choices=["replay", "nmpc"],
                   help="fly the plan's exact kinematics (replay) or under the NMPC (nmpc)")
    p.add_argument("--time-limit", type=_positive_float, default=None,
                   help="wall-time budget in seconds for each plan and replan (one budget "
                        "for a replan's re-timings and its residual solve, docs/dynamic.md), "
                        "split between the stages as in solve (default: none)")
    p.add_argument("--no-clairvoyant", action="store_true",
                   help="skip the plan with all events known in advance (no regret)")
    p.add_argument("--json", metavar="OUT", type=_output_file, help="write the result as JSON")
    p.add_argument("--plot", metavar="OUT.png", type=_figure_file,
                   help="write the figure of the whole flight")
    p.add_argument("--animate", metavar="OUT.gif", type=_gif_file,
                   help="write an animated GIF of the flight")
    p.add_argument("--frames", type=_frames, default=60,
                   help=f"frames of the animation, at most {_MAX_FRAMES}")
    p.add_argument("--jobs", type=_positive_int, default=1,
                   help="worker processes for the leg tables")
    _plugin_flags(p, "as for solve: --option key=value an allocator option, --option "
                     "NAME.key=value one of the estimator or planner named NAME")

    p = command("plot", _cmd_plot, "redraw a saved result")
    p.add_argument("result")
    p.add_argument("--out", required=True, type=_figure_file)
    p.add_argument("--scenario", help="scenario file, to draw obstacles (default: from result)")

    p = command("follow", _cmd_follow, "simulate path following of a saved plan")
    p.add_argument("result")
    p.add_argument("--scenario", help="scenario file (default: the one named in the result)")
    p.add_argument("--controller", default="nmpc", choices=["nmpc", "pure-pursuit"],
                   help="path-following controller")
    p.add_argument("--jobs", type=_positive_int, default=1,
                   help="worker processes, one UAV's flight each at a time (same tracks)")
    p.add_argument("--json", metavar="OUT", type=_output_file,
                   help="write the result with tracks added")

    p = command("waypoints", _cmd_waypoints,
                "write a saved plan as waypoint missions (QGroundControl, MAVLink, KML, "
                "GeoJSON) and optionally fly them (docs/real-world.md)")
    p.add_argument("result")
    p.add_argument("--format", required=True, choices=["qgc", "mavlink", "kml", "geojson"])
    p.add_argument("--out", required=True, type=_output_folder, help="folder to write into")
    p.add_argument("--tolerance", type=_bounded(float, 0.1, strict=False), default=2.0,
                   metavar="M", help="largest distance in metres of the waypoint polyline from "
                                     "the planned path, at least 0.1")
    p.add_argument("--origin", type=_latlon_flag, metavar="LAT,LON",
                   help="place a result of a metre scenario: its origin in degrees")
    p.add_argument("--check", action="store_true",
                   help="fly the waypoints under L1 guidance and check the coalitions' "
                        "arrival spreads (exit 3 beyond the bound)")

    p = command("generate", _cmd_generate, "write random scenario files")
    p.add_argument("--uavs", type=_positive_int, required=True)
    p.add_argument("--targets", type=_positive_int, required=True)
    p.add_argument("--count", type=_positive_int, default=1, help="scenarios to write")
    p.add_argument("--seed", type=_nonnegative_int, default=0,
                   help="seed of the estimator, allocator and planner")
    p.add_argument("--obstacles", type=_nonnegative_int, default=4,
                   help="obstacles per scenario")
    p.add_argument("--coalitions", action="store_true",
                   help="coalition-forcing distribution (requirements above one UAV's load)")
    p.add_argument("--events", type=_nonnegative_int, default=0, metavar="K",
                   help="add K random [[events]] (for missionopt simulate and bench)")
    p.add_argument("--event-kinds", default=None, metavar="KINDS",
                   help="comma-separated kinds the random events are drawn from (default all "
                        "but target_window)")
    p.add_argument("--constraints", action="store_true",
                   help="add random time windows, service times, precedences and rules that "
                        "a witness plan meets (docs/benchmarks.md)")
    p.add_argument("--out", required=True, type=_output_folder)

    p = command("bench", _cmd_bench, "benchmark allocators against exact solutions")
    p.add_argument("--instances", default=None,
                   help="a scenario file, a folder or a tree (required unless --report-only)")
    p.add_argument("--solvers", default=None,
                   help="comma-separated allocators, or all (every registered one) "
                        "(default: negotiation,milp,milp-cg,pso,welfare)")
    p.add_argument("--estimator", default="straight", help="leg-length estimator")
    p.add_argument("--planner", default="none", help="coalition path planner (none: no paths)")
    p.add_argument("--seeds", type=_positive_int, default=1,
                   help="runs per instance and solver, each with its own spawned seed")
    p.add_argument("--seed", type=_nonnegative_int, default=0,
                   help="root seed every run's seeds are spawned from")
    p.add_argument("--jobs", type=_jobs, default="auto",
                   help="worker processes, or auto: the cores this process may use "
                        "(same rows for any number)")
    p.add_argument("--scheduler", default=None,
                   help="Dask scheduler address tcp://HOST:PORT (default: none, run locally)")
    p.add_argument("--time-limit", type=_positive_float, default=60.0,
                   help="wall-time budget in seconds of each run, split between the stages as "
                        "in solve")
    p.add_argument("--out", default="bench-out", type=_output_folder,
                   help="output folder: results.jsonl, report.html, gaps.csv, summary.txt, "
                        "figures/")
    p.add_argument("--resume", action="store_true",
                   help="keep the rows of --out/results.jsonl and run only the rest")
    p.add_argument("--report-only", action="store_true",
                   help="run nothing: rebuild the report files of --out from its "
                        "results.jsonl (e.g. after an interrupted sweep)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    _plugin_flags(p, "--option SOLVER.key=value sets one solver's option, --option key=value "
                     "every listed solver's that has it")
    return parser


def _plugin_flags(p: argparse.ArgumentParser, option_help: str) -> None:
    p.add_argument("--plugin", action="append", default=[], metavar="MODULE",
                   help="import MODULE (on the Python path) first, so that it registers its "
                        "solvers (repeatable; entry-point plugins need no flag)")
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                   help=f"a solver option, typed by its options schema (repeatable): "
                        f"{option_help}")


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    with handled():  # SIGTERM unwinds like Ctrl-C; a second signal ends the process
        status = _run(args)
    kernels = sys.modules.get("missionopt.geometry.kernel_cache")
    if kernels is not None and status not in (EXIT_INTERRUPTED, EXIT_TERMINATED):
        kernels.fill_after_command()  # a run on the twin: compile for the runs after it
    return status


def _run(args: argparse.Namespace) -> int:
    # No Python warning reaches the terminal: solve records those of its own work in the
    # result's warnings; spawned workers inherit the filter through the environment.
    saved_filter = os.environ.get("PYTHONWARNINGS")
    os.environ["PYTHONWARNINGS"] = "ignore"
    from .watchdog import SolverOverrun, hard_exit

    # A solver stuck past its cap in native code ends solve and simulate (exit 1, one line).
    hard_exit(args.command in ("solve", "simulate"))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return int(args.handler(args))
    except SolverOverrun as exc:  # a solver's fault, not missionopt's
        print(f"missionopt: solver fault: {exc}", file=sys.stderr)
        return EXIT_INTERNAL
    except ScenarioError as exc:
        print(f"missionopt: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except UsageError as exc:
        print(f"missionopt: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except BrokenPipeError:  # output piped into a reader that stopped early, e.g. head
        sys.stderr.close()
        return EXIT_OK
    except KeyboardInterrupt:
        print("missionopt: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Terminated:
        print("missionopt: terminated", file=sys.stderr)
        return EXIT_TERMINATED
    except SolverFault as exc:  # the solver's fault, not missionopt's: no traceback
        print(f"missionopt: solver fault: {exc}", file=sys.stderr)
        return EXIT_INTERNAL
    except Exception as exc:
        if os.environ.get("MISSIONOPT_DEBUG"):
            raise
        message = f"{type(exc).__name__}: {exc}".replace("\n", " ")
        print(f"missionopt: internal error: {message} (set MISSIONOPT_DEBUG=1 for a traceback)",
              file=sys.stderr)
        return EXIT_INTERNAL
    finally:
        if saved_filter is None:
            os.environ.pop("PYTHONWARNINGS", None)
        else:
            os.environ["PYTHONWARNINGS"] = saved_filter


if __name__ == "__main__":
    sys.exit(main())
