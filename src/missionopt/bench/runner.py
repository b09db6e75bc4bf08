"""Sweeps: one run per (instance, solver, seed), each finished row logged at once.

Runs execute serially, on a local process pool, or on a Dask cluster, with every finished row
appended to ``results.jsonl`` at once.

Determinism: each run's seeds are spawned from the root seed by ``numpy.random.SeedSequence``
keyed by the instance and the seed index (the leg-length estimator's seed, shared by every
solver so they all see the same leg table) and additionally by the solver (the solver's own
seed). Nothing depends on the worker, the order of completion or the number of jobs.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..allocation.constraints import UnsupportedModel
from ..interrupts import check as check_interrupt
from ..jsonsafe import finite
from ..limits import SizeLimitError, check_size
from ..outputs import OutputPathError, check_folder
from ..parallel import signals_deferred
from ..registry import ALLOCATORS, ESTIMATORS, NO_PLANNER, load_plugin, planner_registration
from ..results import SolutionStatus, Termination
from ..scenario import write_atomic
from ..watchdog import SolverOverrun, cap
from .report import FIGURES_FOLDER, REPORT_FILES, finalize
from .rows import allocation_row, mission_row
from .suites import Suite, discover
from .watched import run_watched

ALL_SOLVERS = "all"  # --solvers all: every registered allocator
# Without --solvers: the heuristics of the paper's Fig. 7 and both exact methods. A suite whose
# manifest lists its solvers runs only those of these (the others give skipped rows), so
# milp-cg runs where a manifest names it (paper-mc: its certified gaps at every size) and in
# folders without a manifest.
DEFAULT_SOLVERS = ("negotiation", "milp", "milp-cg", "pso", "welfare")
RESULTS_LOG = "results.jsonl"
_POOL_RETRIES = 2  # a run whose worker died is retried this often, then recorded as an error

RowKey = tuple[str, str, str, int, str, str]


def usable_cores() -> int:
    """The cores this process may run on (``--jobs auto``): its CPU affinity, not the
    machine's core count, so a container or ``taskset`` limit is respected."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # no affinity API (macOS)
        return os.cpu_count() or 1


@dataclass(frozen=True)
class BenchOptions:
    """A sweep's settings (the ``missionopt bench`` flags). ``plugins`` are modules imported
    in every worker before it runs, e.g. ones registering user allocators (plugins installed
    with an entry point need no naming). ``options`` maps a solver to keyword options that
    override its suite's (``--option``)."""

    instances: Path
    solvers: tuple[str, ...] = DEFAULT_SOLVERS
    estimator: str = "straight"
    planner: str = "none"
    seeds: int = 1
    jobs: int = 1
    scheduler: str | None = None
    time_limit: float = 60.0
    out: Path = Path("bench-out")
    resume: bool = False
    root_seed: int = 0
    progress: bool = True
    plugins: tuple[str, ...] = ()
    options: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)

    def check(self) -> None:
        if isinstance(self.solvers, str) or not all(isinstance(s, str) for s in self.solvers):
            raise TypeError(f"BenchOptions.solvers must be a tuple of allocator names, e.g. "
                            f"('milp',), got {self.solvers!r}")
        if not self.solvers:
            raise ValueError("bench needs at least one solver (--solvers)")
        if len(set(self.solvers)) != len(self.solvers):
            raise ValueError(f"bench: a solver is named twice in {','.join(self.solvers)}")
        planner_registration(self.planner)  # ValueError naming the known planners
        if self.seeds < 1 or self.jobs < 1:
            raise ValueError("bench needs --seeds >= 1 and --jobs >= 1")
        if not (self.time_limit > 0 and math.isfinite(self.time_limit)):
            raise ValueError(f"bench needs a positive, finite --time-limit, got {self.time_limit}")
        if self.root_seed < 0:
            raise ValueError(f"bench needs a root seed >= 0, got {self.root_seed}")
        if self.scheduler is not None and not self.scheduler.strip():
            raise ValueError("bench: --scheduler needs an address such as tcp://HOST:PORT")


@dataclass(frozen=True)
class RunSpec:
    """One run, self-contained and picklable, so any worker can execute it."""

    suite: str
    instance: str
    path: str
    n_uavs: int
    n_targets: int
    solver: str
    seed: int
    run_seed: int
    estimator_seed: int
    estimator: str
    planner: str
    time_limit: float
    options: Mapping[str, Any] = field(default_factory=dict)
    skip: str | None = None
    plugins: tuple[str, ...] = ()
    invalid: str | None = None  # the instance's validation error: an error row, not a run

    @property
    def settled(self) -> bool:
        """Known without running: a skipped or an invalid instance's row."""
        return self.skip is not None or self.invalid is not None

    @property
    def key(self) -> RowKey:
        return (self.suite, self.instance, self.solver, self.seed, self.estimator, self.planner)

    def base_row(self) -> dict[str, Any]:
        return {"suite": self.suite, "instance": self.instance, "solver": self.solver,
                "seed": self.seed, "estimator": self.estimator, "planner": self.planner,
                "n_uavs": self.n_uavs, "n_targets": self.n_targets, "run_seed": self.run_seed,
                "time_limit": self.time_limit}


def row_key(row: Mapping[str, Any]) -> RowKey:
    return (str(row["suite"]), str(row["instance"]), str(row["solver"]), int(row["seed"]),
            str(row["estimator"]), str(row["planner"]))


def _word(text: str) -> int:
    """A stable 32-bit word of ``text`` (Python's str hash is salted per process)."""
    return int.from_bytes(hashlib.sha256(text.encode("utf-8")).digest()[:4], "little")


def run_seeds(root_seed: int, suite: str, instance: str, solver: str, index: int
              ) -> tuple[int, int]:
    """(solver seed, estimator seed) of one run, independent of where and when it runs."""
    where = _word(f"{suite}/{instance}")
    solver_seq = np.random.SeedSequence(root_seed, spawn_key=(where, _word(solver), index))
    estimator_seq = np.random.SeedSequence(root_seed, spawn_key=(where, 0, index))
    return (int(solver_seq.generate_state(1)[0]), int(estimator_seq.generate_state(1)[0]))


def plan_runs(suites: Sequence[Suite], options: BenchOptions) -> list[RunSpec]:
    specs = []
    for suite in suites:
        for instance in suite.instances:
            for index in range(options.seeds):
                for solver in options.solvers:
                    run_seed, estimator_seed = run_seeds(options.root_seed, suite.name,
                                                         instance.name, solver, index)
                    specs.append(RunSpec(
                        suite=suite.name, instance=instance.name, path=str(instance.path),
                        n_uavs=instance.n_uavs, n_targets=instance.n_targets, solver=solver,
                        seed=index, run_seed=run_seed, estimator_seed=estimator_seed,
                        estimator=options.estimator, planner=options.planner,
                        time_limit=options.time_limit,
                        options={**suite.options.get(solver, {}),
                                 **options.options.get(solver, {})},
                        skip=None if instance.problem is not None else
                        suite.skip_reason(solver, instance)
                        or _size_refusal(instance, solver, options),
                        plugins=options.plugins, invalid=instance.problem))
    keys = [s.key for s in specs]
    if len(set(keys)) != len(keys):
        raise ValueError("bench: two suites share a name and an instance; rename a suite "
                         "(suite.name in suite.toml)")
    return specs


def _size_refusal(instance: Any, solver: str, options: BenchOptions) -> str | None:
    """The documented size limit ``instance`` breaks for this run, if any."""
    try:
        check_size(instance, solver, options.estimator, options.planner)
    except SizeLimitError as exc:
        return str(exc)
    return None


def _one_line(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}".replace("\n", " ")[:500]


def error_row(spec: RunSpec, message: str) -> dict[str, Any]:
    return {**spec.base_row(), "status": "error", "termination": Termination.ERROR,
            "solution_status": SolutionStatus.NONE, "solver_status": "error", "feasible": False,
            "utility": None, "planned_utility": None, "mission_time": None, "runtime": None,
            "estimate_time": None, "solver_bound": None, "message": message,
            "coalitions": None, "sequences": None}


def skipped_row(spec: RunSpec, reason: str) -> dict[str, Any]:
    return {**error_row(spec, reason), "status": "skipped", "termination": None,
            "solver_status": "skipped"}


def overrun_row(spec: RunSpec, elapsed: float, message: str | None = None) -> dict[str, Any]:
    """A run the watchdog stopped past its cap: ``time_limit``, without a plan."""
    message = message or (f"{spec.solver} ran past its time limit: killed after "
                          f"{elapsed:.1f} s, budget {spec.time_limit:g} s + grace "
                          f"{cap(spec.time_limit) - spec.time_limit:.1f} s")
    return {**error_row(spec, message), "status": "time_limit",
            "termination": Termination.TIME_LIMIT, "solver_status": "time_limit",
            "runtime": elapsed}


def execute(spec: RunSpec) -> dict[str, Any]:
    """Run one spec and return its row; never raises (an exception becomes an error row; a
    refusal as too large, such as brute force's joint-plan limit, or of a model the solver
    cannot honour, a skipped row)."""
    if spec.invalid is not None:
        return error_row(spec, spec.invalid)
    if spec.skip is not None:
        return skipped_row(spec, spec.skip)
    try:
        for module in spec.plugins:
            load_plugin(module)
        return _execute(spec)
    except (SizeLimitError, UnsupportedModel) as exc:
        return skipped_row(spec, str(exc))
    except SolverOverrun as exc:
        return overrun_row(spec, exc.elapsed, str(exc))
    except Exception as exc:
        return error_row(spec, _one_line(exc))


def _execute(spec: RunSpec) -> dict[str, Any]:
    """One run through ``solve``'s own path (:func:`missionopt.pipeline.plan`), its
    ``--time-limit`` split between the stages as ``solve`` splits it."""
    from ..pipeline import SolveOptions, plan
    from ..pipeline.options import Stages
    from ..scenario import load_scenario

    scenario = load_scenario(spec.path)
    if scenario.events:
        from .dynamic import execute_dynamic

        return execute_dynamic(spec, scenario)
    options = SolveOptions(estimator=spec.estimator, allocator=spec.solver,
                           planner=spec.planner, seed=spec.estimator_seed,
                           time_limit=spec.time_limit, allocator_options=dict(spec.options))
    # The solvers' modules are imported before the run's budget starts (a worker's first
    # run would pay seconds of imports out of it).
    Stages.of(options)
    if spec.planner != NO_PLANNER:
        # One seed per (instance, seed index) for every solver: plan() spawns the estimator's
        # seed from it, so all solvers are compared on the same leg table.
        tic = time.perf_counter()
        mission = plan(scenario, options)
        return mission_row(spec, mission, time.perf_counter() - tic)
    # Without a planner the leg table is the instance's estimator seed's, the solver's seed
    # its own run seed.
    mission = plan(scenario, options, seeds=(spec.estimator_seed, spec.run_seed, None))
    return allocation_row(spec, mission)


# ---------------------------------------------------------------------------- results log


STATUSES = ("optimal", "time_limit", "feasible", "infeasible", "error", "skipped")
_TEXT_FIELDS = ("suite", "instance", "solver", "estimator", "planner", "solver_status",
                "message")
_COUNT_FIELDS = ("seed", "n_uavs", "n_targets", "run_seed")
_NUMBER_FIELDS = ("utility", "planned_utility", "mission_time", "runtime", "estimate_time",
                  "solver_bound", "time_limit")
_PLAN_FIELDS = ("coalitions", "sequences")


def check_row(row: Any) -> None:
    """Raise ``ValueError("FIELD: PROBLEM")`` unless ``row`` is a well-formed bench row, so
    that a hand-edited or foreign line never reaches the reports."""
    if not isinstance(row, dict):
        raise ValueError(f"row: must be a JSON object, got {type(row).__name__}")
    for name in (*_TEXT_FIELDS, *_COUNT_FIELDS, *_NUMBER_FIELDS, "status", "feasible"):
        if name not in row:
            raise ValueError(f"{name}: missing")
    for name in _TEXT_FIELDS:
        if not isinstance(row[name], str):
            raise ValueError(f"{name}: must be a string, got {row[name]!r:.60}")
    for name in _COUNT_FIELDS:
        value = row[name]
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise ValueError(f"{name}: must be a whole number >= 0, got {value!r:.60}")
    for name in _NUMBER_FIELDS:
        value = row[name]
        if value is not None and (isinstance(value, bool) or not isinstance(value, int | float)
                                  or not math.isfinite(value)):
            raise ValueError(f"{name}: must be a finite number or null, got {value!r:.60}")
    if row["status"] not in STATUSES:
        raise ValueError(f"status: must be one of {', '.join(STATUSES)}, got {row['status']!r:.60}")
    if not isinstance(row["feasible"], bool):
        raise ValueError(f"feasible: must be true or false, got {row['feasible']!r:.60}")
    if row["feasible"] and row["status"] in ("error", "skipped"):
        raise ValueError(f"feasible: true on a run with status {row['status']!r}")
    for name in _PLAN_FIELDS:
        plan = row.get(name)
        if plan is not None and not (
                isinstance(plan, dict) and all(
                    isinstance(v, list) and all(isinstance(x, str) for x in v)
                    for v in plan.values())):
            raise ValueError(f"{name}: must map ids to lists of ids, got {plan!r:.60}")


def typed_row(row: dict[str, Any]) -> dict[str, Any]:
    """``row`` read from the log with its ``termination`` and ``solution_status`` as the
    enums of :mod:`missionopt.results` (``ValueError("FIELD: PROBLEM")`` for another value).
    A skipped row has no termination; a row from before these fields has neither."""
    for name, kind in (("termination", Termination), ("solution_status", SolutionStatus)):
        value = row.get(name)
        if value is None:
            continue
        try:
            row[name] = kind(value)
        except ValueError:
            raise ValueError(f"{name}: must be one of {', '.join(kind)}, got "
                             f"{value!r:.60}") from None
    return row


class ResultLog:
    """``results.jsonl``: one JSON row per line, appended and fsynced as runs finish.

    Opening it with ``resume`` keeps the rows already there (a torn last line from a crash,
    one without its newline, is dropped; error rows are dropped so they run again) and
    rewrites the file atomically without them; without ``resume`` the file starts empty.
    Any other line that is not a well-formed row is refused (``ValueError`` naming the file,
    the line and the field) and the file left as it is. Rows are deduplicated by key.
    """

    def __init__(self, path: Path, resume: bool) -> None:
        self.path = path
        self.rows: dict[RowKey, dict[str, Any]] = {}
        if resume and path.is_file():
            for row in _read_log(path):
                if row["status"] != "error":
                    self.rows[row_key(row)] = row
        write_atomic(path, "".join(_json_line(r) for r in self.rows.values()))
        self._handle = open(path, "a", encoding="utf-8")  # noqa: SIM115 - kept open for appends

    def __contains__(self, key: RowKey) -> bool:
        return key in self.rows

    def append(self, row: dict[str, Any]) -> bool:
        """Write ``row`` durably; False (and nothing written) if its key is already there."""
        key = row_key(row)
        if key in self.rows:
            return False
        self._handle.write(_json_line(row))
        self._handle.flush()
        os.fsync(self._handle.fileno())
        self.rows[key] = row
        return True

    def close(self) -> None:
        self._handle.close()


def _read_log(path: Path, resuming: bool = True) -> Iterator[dict[str, Any]]:
    text = path.read_text(encoding="utf-8", errors="replace")
    lines = text.split("\n")
    hint = "fix or delete the line" + (", or run without --resume" if resuming else "")
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except ValueError:
            if number == len(lines):
                return  # torn: the crash came before the newline
            raise ValueError(f"{path}: line {number}: not a JSON row; {hint}") from None
        try:
            check_row(row)
            typed = typed_row(row)
        except ValueError as exc:
            raise ValueError(f"{path}: line {number}: {exc}; {hint}") from None
        yield typed


def _json_line(row: Mapping[str, Any]) -> str:
    return json.dumps(finite(row), sort_keys=True) + "\n"


# ---------------------------------------------------------------------------- executors


def trusted(solver: str) -> bool:
    """A built-in allocator, known to keep its budget: with ``--jobs 1`` it runs in the
    bench's own process. Any other runs in a worker the watchdog can kill."""
    entry = ALLOCATORS.get(solver)
    return (solver in ALLOCATORS.builtin
            and getattr(entry.factory, "__module__", "").startswith("missionopt."))


def _for_worker(spec: RunSpec) -> RunSpec | None:
    """``spec`` with the module that registers its solver among the worker's imports; None
    for a solver defined in the main script, which a worker cannot import."""
    module = getattr(ALLOCATORS.get(spec.solver).factory, "__module__", None)
    if module is None or module == "__main__":
        return None
    return spec if module in spec.plugins else replace(spec, plugins=(*spec.plugins, module))


def _watched(specs: Sequence[RunSpec], jobs: int) -> Iterator[dict[str, Any]]:
    yield from run_watched(specs, jobs, execute, overrun_row, _lost_row, _POOL_RETRIES)


def _lost_row(spec: RunSpec, attempts: int) -> dict[str, Any]:
    return error_row(spec, f"worker died {attempts} times running it")


def _serial(specs: Sequence[RunSpec]) -> Iterator[dict[str, Any]]:
    """``--jobs 1``: built-ins (and solvers of the main script) in this process, one run at a
    time; every other solver in one watched worker."""
    remote = [r for r in (None if trusted(s.solver) else _for_worker(s) for s in specs) if r]
    watched = {r.key for r in remote}
    for spec in specs:
        if spec.key not in watched:
            row = execute(spec)
            check_interrupt()  # one a solver's native code swallowed: the run is dropped
            yield row
    if remote:
        yield from _watched(remote, 1)


def dask_client(address: str) -> Any:
    """A client of the Dask scheduler at ``address``; ValueError when it cannot be reached."""
    try:
        from distributed import Client
    except ImportError:
        raise ValueError("--scheduler needs dask distributed (pip install 'missionopt[dist]')"
                         ) from None
    try:
        return Client(address, timeout=30)
    except ValueError as exc:  # a malformed address: distributed's message names no flag
        problem = " ".join(str(exc).split())
        raise ValueError(f"--scheduler {address}: {problem}") from None
    except (OSError, TimeoutError) as exc:
        raise ValueError(f"cannot reach the Dask scheduler at {address}: {_one_line(exc)}"
                         ) from None


def _dask(specs: Sequence[RunSpec], client: Any) -> Iterator[dict[str, Any]]:
    """The same runs on a Dask distributed cluster. The scheduler reruns a task whose worker
    was lost; a task that keeps killing workers comes back as an error row."""
    from distributed import as_completed

    with client:
        keys = [f"missionopt-bench-{_word(json.dumps(s.key))}-{i}" for i, s in enumerate(specs)]
        futures = client.map(execute, list(specs), key=keys, retries=_POOL_RETRIES)
        by_key = {f.key: s for f, s in zip(futures, specs, strict=True)}
        try:
            for future in as_completed(futures):
                spec = by_key[future.key]
                try:
                    yield future.result()
                except Exception as exc:
                    yield error_row(spec, f"lost on the cluster: {_one_line(exc)}")
        finally:
            client.cancel(futures)


def execute_all(specs: Sequence[RunSpec], options: BenchOptions,
                client: Any = None) -> Iterator[dict[str, Any]]:
    """Rows of ``specs`` in completion order, on the executor the options ask for (with a
    ``--scheduler``, through ``client`` when given, else a new one)."""
    for spec in specs:
        if spec.settled:
            yield execute(spec)
    runs = [s for s in specs if not s.settled]
    if not runs:
        return
    if options.scheduler is not None:
        yield from _dask(runs, client if client is not None else dask_client(options.scheduler))
    elif options.jobs > 1:
        yield from _watched([s if trusted(s.solver) else _for_worker(s) or s for s in runs],
                            options.jobs)
    else:
        yield from _serial(runs)


@dataclass(frozen=True)
class SweepPlan:
    """What a sweep is about to do, known before any run: ``runs`` solver runs to make now,
    ``skipped`` rows recorded as skipped without running (a solver the suite does not list,
    a size limit), ``invalid`` error rows of instance files that are not valid scenarios,
    ``logged`` rows kept from the log (``--resume``), on ``jobs`` workers (None: a Dask
    cluster); ``settled`` holds the keys of the rows known without running."""

    runs: int
    skipped: int
    invalid: int
    logged: int
    jobs: int | None
    settled: frozenset[RowKey] = frozenset()

    def line(self) -> str:
        where = "on a Dask cluster" if self.jobs is None else \
            f"{self.jobs} at a time" if self.jobs > 1 else "one at a time"
        parts = [f"{self.skipped} rows skipped without running"]
        if self.invalid:
            parts.append(f"{self.invalid} error rows of invalid instances")
        if self.logged:
            parts.append(f"{self.logged} rows kept from the log")
        return f"bench: {self.runs} runs to make, {where}; {', '.join(parts)}"


def eta_seconds(elapsed: float, done_budget: float, pending_budget: float) -> float | None:
    """The time left, each pending run weighed by its budget: the elapsed time per second of
    budget finished so far, times the budget still pending (None before any run finished)."""
    if done_budget <= 0:
        return None
    return elapsed * pending_budget / done_budget


class _Progress:
    """The bar of a sweep: it counts runs (skipped rows and rows from the log are not runs),
    and its ETA weighs the pending runs by their time limits."""

    def __init__(self, runs: Sequence[RunSpec], enabled: bool) -> None:
        from tqdm import tqdm

        self.total = len(runs)
        self.done = 0
        self.done_budget = 0.0
        self.pending_budget = float(sum(s.time_limit for s in runs))
        self.errors = 0
        self.started = time.perf_counter()
        self.bar = tqdm(total=self.total, disable=not enabled, file=sys.stderr,
                        unit="run", dynamic_ncols=True, desc="bench",
                        bar_format="{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} "
                                   "runs [{elapsed}{postfix}]")

    def finished(self, row: Mapping[str, Any]) -> None:
        """One run's row is in the log."""
        from tqdm import tqdm

        budget = float(row.get("time_limit") or 0.0)
        self.done += 1
        self.done_budget += budget
        self.pending_budget = max(self.pending_budget - budget, 0.0)
        self.errors += row["status"] == "error"
        eta = eta_seconds(time.perf_counter() - self.started, self.done_budget,
                          self.pending_budget)
        parts = [] if eta is None else [f"{tqdm.format_interval(eta)} left"]
        self.bar.set_postfix_str(", ".join([*parts, f"{self.errors} errors"]), refresh=False)
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


def _progress(runs: Sequence[RunSpec], enabled: bool) -> _Progress:
    return _Progress(runs, enabled)


def _resolve_solvers(options: BenchOptions) -> BenchOptions:
    """Import the plugins, expand ``all`` to every registered allocator, and fail fast, in
    the main process, on solver and estimator names nobody registered."""
    for module in options.plugins:
        try:
            load_plugin(module)
        except ValueError as exc:
            raise ValueError(f"bench: {exc}") from None
    if ALL_SOLVERS in options.solvers:
        if options.solvers != (ALL_SOLVERS,):
            raise ValueError(f"bench: --solvers {ALL_SOLVERS} stands alone, got "
                             f"{','.join(options.solvers)}")
        options = replace(options, solvers=loadable_allocators())
    for solver in options.solvers:
        ALLOCATORS.get(solver)
    ESTIMATORS.get(options.estimator)
    return options


def loadable_allocators(warn: bool = True) -> tuple[str, ...]:
    """Every registered allocator; an installed plugin that cannot be loaded is left out
    (with a warning naming it), so that one broken plugin does not stop ``--solvers all``."""
    names = []
    for name in ALLOCATORS.names():
        try:
            ALLOCATORS.get(name)
        except ValueError as exc:
            if warn:
                print(f"missionopt: warning: bench: --solvers all leaves out allocator "
                      f"{name!r}: {exc}", file=sys.stderr)
            continue
        names.append(name)
    return tuple(names)


@contextlib.contextmanager
def out_lock(out: Path) -> Iterator[None]:
    """Hold an exclusive lock on the ``--out`` folder (``flock`` on the folder itself, so no
    lock file is left behind and a killed bench releases it). A second bench on a busy folder
    is refused at once rather than queued: interleaved writers would lose rows."""
    import fcntl

    handle = os.open(out, os.O_RDONLY)
    try:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ValueError(f"{out}: another missionopt bench is writing to this folder; "
                             "wait for it to finish or choose another --out") from None
        yield
    finally:
        os.close(handle)


def _check_runs(options: BenchOptions, specs: Sequence[RunSpec]) -> None:
    """Fail fast, in the main process, on options outside a solver's schema and on solvers
    the worker processes could not find."""
    entries = {solver: ALLOCATORS.get(solver) for solver in options.solvers}
    for spec in specs:
        if spec.skip is None:
            entries[spec.solver].check_options(spec.options)
    unknown = set(options.options) - set(options.solvers)
    if unknown:
        raise ValueError(f"bench: options given for {', '.join(sorted(unknown))}, which "
                         f"--solvers does not list")
    if options.jobs > 1 or options.scheduler is not None:
        # Workers do not run the user's main script, so they cannot see what it defines.
        for entry in entries.values():
            if getattr(entry.factory, "__module__", None) == "__main__":
                raise ValueError(
                    f"bench: allocator {entry.name!r} is defined in the main script, which "
                    "worker processes do not run; move it into a module and name it in "
                    "plugins (--plugin MODULE), or use jobs=1")


def check_bench_outputs(out: Path) -> None:
    """Refuse (``ValueError`` naming ``--out``) an ``out`` that is not a folder, or holding
    a file the bench writes that exists and is not a regular file, before any run."""
    try:
        check_folder(out, (RESULTS_LOG, *REPORT_FILES))
        figures = out / FIGURES_FOLDER
        if figures.is_dir():
            check_folder(figures, sorted(p.name for p in figures.iterdir()
                                         if p.suffix == ".png"))
        else:
            check_folder(figures)
    except OutputPathError as exc:
        raise ValueError(f"{exc} (--out)") from None


def run_bench(options: BenchOptions,
              on_row: Callable[[dict[str, Any]], None] | None = None,
              on_plan: Callable[[SweepPlan], None] | None = None) -> Any:
    """Run the sweep and write ``results.jsonl``, ``results.csv``, ``results.json`` and the
    figures into ``options.out``; return the :class:`~missionopt.bench.report.BenchReport`.
    ``on_plan`` gets the :class:`SweepPlan` before the first run, ``on_row`` every row as it
    is written. Interrupted (Ctrl-C, SIGTERM), it writes the report of the rows finished so
    far before the interrupt propagates. ``ValueError`` on bad input, and when another bench
    holds ``options.out``."""
    options.check()
    options = _resolve_solvers(options)
    suites = discover(options.instances)
    specs = plan_runs(suites, options)
    _check_runs(options, specs)
    out = Path(options.out)
    check_bench_outputs(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"{out}: cannot create the output folder ({exc.strerror}) "
                         "(--out)") from None
    with out_lock(out):
        # Reach the cluster before the log is touched: a bad address must not empty it.
        client = dask_client(options.scheduler) if options.scheduler is not None else None
        try:
            log = ResultLog(out / RESULTS_LOG, options.resume)
        except BaseException:
            if client is not None:
                client.close()
            raise
        todo = [s for s in specs if s.key not in log]
        started = time.perf_counter()
        runs = [s for s in todo if not s.settled]
        plan = SweepPlan(runs=len(runs), skipped=sum(s.skip is not None for s in todo),
                         invalid=sum(s.invalid is not None for s in todo),
                         logged=len(specs) - len(todo),
                         jobs=None if options.scheduler is not None else options.jobs,
                         settled=frozenset(s.key for s in todo if s.settled))
        if on_plan is not None:
            on_plan(plan)
        ran = 0
        interrupted = False
        bar = _progress(runs, options.progress)
        try:
            for row in execute_all(todo, options, client):
                # A row written and not yet counted by on_row would be misreported on Ctrl-C.
                with signals_deferred():
                    if not log.append(row):
                        continue
                    if on_row is not None:
                        on_row(row)
                if row_key(row) not in plan.settled:
                    # A run refused at run time (brute force's joint-plan limit) is a skipped
                    # row, as the report counts it; the bar counted it as pending all along.
                    ran += row["status"] != "skipped"
                    bar.finished(row)
        except BaseException as exc:
            interrupted = not isinstance(exc, Exception)  # Ctrl-C, SIGTERM, not a fault
            raise
        finally:
            bar.close()
            log.close()
            if client is not None:
                client.close()
            if interrupted:
                # The report of the rows that finished, without figures (drawing them takes
                # seconds; --report-only does): a second signal stops this at once, and
                # every file is replaced atomically or not at all.
                with contextlib.suppress(Exception):
                    finalize(list(log.rows.values()), suites, options, out, ran=ran,
                             elapsed=time.perf_counter() - started, figures=False)
        # Everything in the log: a resumed sweep with another estimator or solver list adds.
        return finalize(list(log.rows.values()), suites, options, out, ran=ran,
                        elapsed=time.perf_counter() - started)


def _rebuilt_options(rows: Sequence[Mapping[str, Any]], out: Path) -> BenchOptions:
    """The settings a log's rows show (solvers, estimators, planners, seeds, time limits)."""
    names = list(dict.fromkeys(str(r["solver"]) for r in rows))
    solvers = tuple([s for s in DEFAULT_SOLVERS if s in names]
                    + [s for s in names if s not in DEFAULT_SOLVERS])
    return BenchOptions(
        instances=out, solvers=solvers,
        estimator=",".join(sorted({str(r["estimator"]) for r in rows})),
        planner=",".join(sorted({str(r["planner"]) for r in rows})),
        seeds=1 + max(int(r["seed"]) for r in rows),
        time_limit=max((float(r["time_limit"]) for r in rows if r["time_limit"] is not None),
                       default=math.nan),
        out=out, progress=False)


def report_only(out: str | os.PathLike[str]) -> Any:
    """Rebuild ``report.html``, ``gaps.csv``, ``summary.txt``, ``results.csv``,
    ``results.json`` and the figures in ``out`` from ``out/results.jsonl`` alone, running
    nothing (the report of an interrupted or crashed sweep, or of one whose report files were
    deleted). ``ValueError`` naming the file (and line) when the log is missing or malformed,
    and when another bench holds ``out``."""
    out = Path(out)
    path = out / RESULTS_LOG
    if not path.is_file():
        problem = "is not a file" if path.exists() else "not found"
        raise ValueError(f"{path}: {problem}; --report-only rebuilds the report from the "
                         "results.jsonl an earlier bench wrote into --out")
    with out_lock(out):
        rows = list(_read_log(path, resuming=False))
        if not rows:
            raise ValueError(f"{path}: holds no rows; nothing to report")
        return finalize(rows, None, _rebuilt_options(rows, out), out, ran=0, elapsed=0.0)
