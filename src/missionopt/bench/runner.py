"""Sweeps: one run per (instance, solver, seed), executed serially, on a local process pool,
or on a Dask cluster, with every finished row appended to ``results.jsonl`` at once.

Determinism: each run's seeds are spawned from the root seed by ``numpy.random.SeedSequence``
keyed by the instance and the seed index (the leg-length estimator's seed, shared by every
solver so they all see the same leg table) and additionally by the solver (the solver's own
seed). Nothing depends on the worker, the order of completion or the number of jobs.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..parallel import spawn_pool
from ..scenario import write_atomic
from .suites import Suite, discover

PLANNERS = ("none", "cpso", "ipopt")
RESULTS_LOG = "results.jsonl"
_POOL_RETRIES = 2  # a run whose worker died is retried this often, then recorded as an error

RowKey = tuple[str, str, str, int, str, str]


@dataclass(frozen=True)
class BenchOptions:
    """A sweep's settings (the ``missionopt bench`` flags). ``plugins`` are modules imported
    in every worker before it runs, e.g. ones registering user allocators."""

    instances: Path
    solvers: tuple[str, ...] = ("negotiation", "milp", "pso", "welfare")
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

    def check(self) -> None:
        if not self.solvers:
            raise ValueError("bench needs at least one solver (--solvers)")
        if len(set(self.solvers)) != len(self.solvers):
            raise ValueError(f"bench: a solver is named twice in {','.join(self.solvers)}")
        if self.planner not in PLANNERS:
            raise ValueError(f"unknown planner {self.planner!r} (known: {', '.join(PLANNERS)})")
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
                        options=dict(suite.options.get(solver, {})),
                        skip=suite.skip_reason(solver, instance), plugins=options.plugins))
    keys = [s.key for s in specs]
    if len(set(keys)) != len(keys):
        raise ValueError("bench: two suites share a name and an instance; rename a suite "
                         "(suite.name in suite.toml)")
    return specs


def _one_line(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}".replace("\n", " ")[:500]


def error_row(spec: RunSpec, message: str) -> dict[str, Any]:
    return {**spec.base_row(), "status": "error", "solver_status": "error", "feasible": False,
            "utility": None, "planned_utility": None, "mission_time": None, "runtime": None,
            "estimate_time": None, "solver_bound": None, "message": message}


def _legs(scenario: Any, estimator: str, seed: int) -> Any:
    from ..allocation import LegTable, straight_legs

    if estimator == "straight":
        return straight_legs(scenario)
    from ..paths.tables import leg_table

    table = leg_table(scenario, estimator, seed=seed)
    return table if isinstance(table, LegTable) else table.table


def execute(spec: RunSpec) -> dict[str, Any]:
    """Run one spec and return its row; never raises (an exception becomes an error row)."""
    if spec.skip is not None:
        return {**error_row(spec, spec.skip), "status": "skipped", "solver_status": "skipped"}
    try:
        for module in spec.plugins:
            importlib.import_module(module)
        return _execute(spec)
    except Exception as exc:
        return error_row(spec, _one_line(exc))


def _execute(spec: RunSpec) -> dict[str, Any]:
    from ..allocation import AllocationProblem, allocate, evaluate
    from ..scenario import load_scenario

    scenario = load_scenario(spec.path)
    if spec.planner != "none":
        return _execute_planned(spec, scenario)
    tic = time.perf_counter()
    problem = AllocationProblem.from_scenario(
        scenario, _legs(scenario, spec.estimator, spec.estimator_seed))
    estimate_time = time.perf_counter() - tic
    tic = time.perf_counter()
    result = allocate(problem, spec.solver, seed=spec.run_seed, time_limit=spec.time_limit,
                      **dict(spec.options))
    runtime = time.perf_counter() - tic
    evaluation = evaluate(problem, result.allocation)
    return _scored_row(spec, result.status, evaluation.feasible, evaluation.utility, None,
                       evaluation.mission_time, runtime, estimate_time, result.bound,
                       result.message or "; ".join(evaluation.violations[:3]))


def _execute_planned(spec: RunSpec, scenario: Any) -> dict[str, Any]:
    from ..pipeline import SolveOptions, plan

    # One seed per (instance, seed index) for every solver: plan() spawns the estimator's
    # seed from it, so all solvers are compared on the same leg table.
    options = SolveOptions(estimator=spec.estimator, allocator=spec.solver,
                           planner=spec.planner, seed=spec.estimator_seed,
                           time_limit=spec.time_limit, allocator_options=dict(spec.options))
    tic = time.perf_counter()
    data = plan(scenario, options).to_json()
    runtime = time.perf_counter() - tic
    planned = data.get("planned") or {}
    timings = data.get("timings") or {}
    return _scored_row(spec, str(data["status"]), bool(data["feasible"]), data["utility"],
                       planned.get("utility"), planned.get("mission_time", data["mission_time"]),
                       runtime, timings.get("estimate"), data.get("bound"),
                       "; ".join(data.get("violations", [])[:3]))


def _scored_row(spec: RunSpec, solver_status: str, feasible: bool, utility: float | None,
                planned_utility: float | None, mission_time: float | None, runtime: float,
                estimate_time: float | None, bound: float | None, message: str
                ) -> dict[str, Any]:
    # The evaluator overrules a solver that calls an infeasible plan optimal or feasible.
    status = solver_status
    if not feasible and solver_status in ("optimal", "feasible"):
        status = "infeasible"
    return {**spec.base_row(), "status": status, "solver_status": solver_status,
            "feasible": feasible, "utility": utility if feasible else None,
            "planned_utility": planned_utility,
            "mission_time": mission_time if feasible else None, "runtime": runtime,
            "estimate_time": estimate_time, "solver_bound": bound, "message": message}


# ---------------------------------------------------------------------------- results log


class ResultLog:
    """``results.jsonl``: one JSON row per line, appended and fsynced as runs finish.

    Opening it with ``resume`` keeps the rows already there (a torn last line from a crash is
    dropped, error rows are dropped so they run again) and rewrites the file atomically
    without them; without ``resume`` the file starts empty. Rows are deduplicated by key.
    """

    def __init__(self, path: Path, resume: bool) -> None:
        self.path = path
        self.rows: dict[RowKey, dict[str, Any]] = {}
        if resume and path.is_file():
            for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
                try:
                    row = json.loads(line)
                    key = row_key(row)
                except (ValueError, KeyError, TypeError):
                    continue  # torn or foreign line
                if row.get("status") != "error":
                    self.rows[key] = row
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


def _json_line(row: Mapping[str, Any]) -> str:
    return json.dumps(_finite(row), sort_keys=True) + "\n"


def _finite(value: Any) -> Any:
    """JSON has no NaN or infinity: write them as null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


# ---------------------------------------------------------------------------- executors


def _serial(specs: Sequence[RunSpec]) -> Iterator[dict[str, Any]]:
    for spec in specs:
        yield execute(spec)


def _process_pool(specs: Sequence[RunSpec], jobs: int) -> Iterator[dict[str, Any]]:
    """A spawn-context pool; if a worker dies, the pool is rebuilt and the unfinished runs are
    resubmitted, each at most ``_POOL_RETRIES`` times before it is recorded as an error."""
    pending = list(specs)
    attempts = dict.fromkeys((s.key for s in specs), 0)
    while pending:
        lost: list[RunSpec] = []
        with spawn_pool(min(jobs, len(pending))) as pool:
            futures = {pool.submit(execute, spec): spec for spec in pending}
            try:
                while futures:
                    done, _ = wait(futures, return_when=FIRST_COMPLETED)
                    for future in done:
                        spec = futures.pop(future)
                        try:
                            row = future.result()
                        except BrokenProcessPool:
                            lost.append(spec)
                            continue
                        yield row
            except BaseException:
                pool.shutdown(wait=False, cancel_futures=True)
                raise
        pending = []
        for spec in lost:
            attempts[spec.key] += 1
            if attempts[spec.key] > _POOL_RETRIES:
                yield error_row(spec, f"worker died {attempts[spec.key]} times running it")
            else:
                pending.append(spec)


def dask_client(address: str) -> Any:
    """A client of the Dask scheduler at ``address``; ValueError when it cannot be reached."""
    try:
        from distributed import Client
    except ImportError:
        raise ValueError("--scheduler needs dask distributed (pip install 'missionopt[dist]')"
                         ) from None
    try:
        return Client(address, timeout=30)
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
    skipped = [s for s in specs if s.skip is not None]
    runs = [s for s in specs if s.skip is None]
    for spec in skipped:
        yield execute(spec)
    if not runs:
        return
    if options.scheduler is not None:
        yield from _dask(runs, client if client is not None else dask_client(options.scheduler))
    elif options.jobs > 1:
        yield from _process_pool(runs, options.jobs)
    else:
        yield from _serial(runs)


def _progress(total: int, initial: int, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, disable=not enabled, file=sys.stderr,
                unit="run", dynamic_ncols=True, desc="bench")


def _check_names(options: BenchOptions) -> None:
    """Fail fast, in the main process, on solver and estimator names nobody registered."""
    from ..allocation import get_allocator
    from ..paths import get_estimator

    for module in options.plugins:
        try:
            importlib.import_module(module)
        except ImportError as exc:
            raise ValueError(f"bench: cannot import plugin {module!r}: {exc}") from None
    for solver in options.solvers:
        get_allocator(solver)
    get_estimator(options.estimator)


def run_bench(options: BenchOptions,
              on_row: Callable[[dict[str, Any]], None] | None = None) -> Any:
    """Run the sweep and write ``results.jsonl``, ``results.csv``, ``results.json`` and the
    figures into ``options.out``; return the :class:`~missionopt.bench.report.BenchReport`."""
    from .report import finalize

    options.check()
    _check_names(options)
    suites = discover(options.instances)
    specs = plan_runs(suites, options)
    out = Path(options.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: exists and is not a folder (--out)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"{out}: cannot create the output folder ({exc.strerror}) "
                         "(--out)") from None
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
    errors = 0
    bar = _progress(len(specs), len(specs) - len(todo), options.progress)
    try:
        for row in execute_all(todo, options, client):
            if log.append(row):
                errors += row["status"] == "error"
                bar.set_postfix(errors=errors, refresh=False)
                bar.update(1)
                if on_row is not None:
                    on_row(row)
    finally:
        bar.close()
        log.close()
        if client is not None:
            client.close()
    # Everything in the log: a resumed sweep with another estimator or solver list adds to it.
    return finalize(list(log.rows.values()), suites, options, out, ran=len(todo),
                    elapsed=time.perf_counter() - started)


def options_json(options: BenchOptions) -> dict[str, Any]:
    data = asdict(options)
    return {k: (str(v) if isinstance(v, Path) else list(v) if isinstance(v, tuple) else v)
            for k, v in data.items()}

