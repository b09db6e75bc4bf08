"""Instance discovery and suite manifests (``suite.toml``).

``--instances`` names a scenario file, a folder, or a tree: every folder below it holding a
``suite.toml`` is a suite; a folder without any manifest is an ad-hoc suite of its scenario
files. The manifest format is documented in ``docs/benchmarks.md``::

    [suite]
    name = "small"                   # default: the folder's name
    description = "..."
    instances = ["*.toml"]           # globs in the folder; default *.toml and *.json
    sweep = true                     # false: left out of a tree's sweep (name the folder)

    [generate]                       # how the instances were made (informational)
    commands = ["missionopt generate ..."]

    [bench]
    solvers = ["negotiation", "milp"]    # solvers that apply; others are recorded "skipped"
    [bench.limits.milp]
    max_targets = 10                     # larger instances: "skipped" instead of run
    max_uavs = 6
    [bench.options.pso]
    iterations = 100                     # keyword options passed to the allocator
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..registry import ALLOCATORS
from ..scenario import ScenarioError, load_scenario

MANIFEST = "suite.toml"
# A folder holding a bench log is a bench output folder (``--out``, possibly the instance
# folder itself): its result files are never instances.
BENCH_LOG = "results.jsonl"
BENCH_FILES = frozenset({"results.json", "results.jsonl", "results.csv", "gaps.csv"})
_SCENARIO_GLOBS = ("*.toml", "*.json")
_LIMIT_KEYS = {"max_targets", "max_uavs"}
# The keys each manifest table may hold; a misspelt key would otherwise be ignored silently.
_MANIFEST_KEYS: Mapping[str, set[str]] = {
    "": {"suite", "generate", "bench"},
    "suite": {"name", "description", "instances", "sweep"},
    "bench": {"solvers", "limits", "options"},
}


@dataclass(frozen=True)
class Instance:
    """One scenario file of a suite; ``name`` is its path relative to the suite folder.
    ``problem`` is the one-line validation error of a file that is not a valid scenario
    (its runs become error rows; sizes are then 0)."""

    suite: str
    name: str
    path: Path
    n_uavs: int
    n_targets: int
    problem: str | None = None

    @property
    def size(self) -> str:
        return f"{self.n_uavs}x{self.n_targets}"


@dataclass(frozen=True)
class Suite:
    """A folder of instances with the bench defaults of its manifest."""

    name: str
    root: Path
    instances: tuple[Instance, ...]
    solvers: tuple[str, ...] | None = None
    limits: Mapping[str, Mapping[str, int]] = field(default_factory=dict)
    options: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    description: str = ""
    manifest: Path | None = None

    def skip_reason(self, solver: str, instance: Instance) -> str | None:
        """Why ``solver`` is not run on ``instance`` in this suite, or None."""
        if self.solvers is not None and solver not in self.solvers:
            return f"suite {self.name!r} does not list solver {solver!r}"
        limit = self.limits.get(solver, {})
        if instance.n_targets > limit.get("max_targets", instance.n_targets):
            return (f"{instance.n_targets} targets exceed {solver}'s limit of "
                    f"{limit['max_targets']} in suite {self.name!r}")
        if instance.n_uavs > limit.get("max_uavs", instance.n_uavs):
            return (f"{instance.n_uavs} UAVs exceed {solver}'s limit of {limit['max_uavs']} "
                    f"in suite {self.name!r}")
        return None


def discover(path: str | Path) -> list[Suite]:
    """The suites named by ``path`` (a scenario file, a suite folder, or a tree of suites)."""
    path = Path(path)
    if not path.exists():
        raise ValueError(f"{path}: no such file or folder")
    if path.is_file():
        if path.name == MANIFEST:
            return [_load_suite(path.parent)]
        suite = _load_suite(path.parent, only=path)
        return [suite]
    if (path / MANIFEST).is_file():
        return [_load_suite(path)]
    manifests = sorted(path.rglob(MANIFEST))
    if manifests:
        # A long suite (``sweep = false``) runs only when its own folder is named.
        suites = [_load_suite(m.parent) for m in manifests if _in_sweep(m)]
        if not suites:
            raise ValueError(f"{path}: every suite below has sweep = false; name a suite "
                             "folder to run it")
        return suites
    suite = _load_suite(path)
    if not suite.instances:
        raise ValueError(f"{path}: no scenario files (*.toml, *.json) and no {MANIFEST} found")
    return [suite]


def _read_manifest(manifest: Path) -> Mapping[str, Any]:
    try:
        return tomllib.loads(manifest.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"{manifest}: cannot read manifest: {exc}") from None


def _in_sweep(manifest: Path) -> bool:
    """False for a suite whose manifest says ``sweep = false``: left out of a tree's sweep.
    A malformed manifest counts as in the sweep, so that loading it reports the problem."""
    head = _read_manifest(manifest).get("suite", {})
    return not (isinstance(head, Mapping) and head.get("sweep") is False)


def _load_suite(root: Path, only: Path | None = None) -> Suite:
    manifest = root / MANIFEST
    doc = _read_manifest(manifest) if manifest.is_file() else {}
    where = str(manifest)
    _known_keys(doc, where, "")
    head = _table(doc.get("suite", {}), where, "suite")
    bench = _table(doc.get("bench", {}), where, "bench")
    _table(doc.get("generate", {}), where, "generate")
    _known_keys(head, where, "suite")
    _known_keys(bench, where, "bench")
    name = head.get("name", root.resolve().name)
    if not isinstance(name, str) or not name.strip():
        raise ValueError(f"{where}: suite.name: must be a non-empty string")
    globs = head.get("instances", list(_SCENARIO_GLOBS))
    if not isinstance(globs, list) or not all(isinstance(g, str) for g in globs):
        raise ValueError(f"{where}: suite.instances: must be an array of glob strings")
    description = head.get("description", "")
    if not isinstance(description, str):
        raise ValueError(f"{where}: suite.description: must be a string")
    sweep = head.get("sweep", True)
    if not isinstance(sweep, bool):
        raise ValueError(f"{where}: suite.sweep: must be true or false, got {sweep!r}")

    solvers = bench.get("solvers")
    if solvers is not None and (not isinstance(solvers, list)
                                or not all(isinstance(s, str) for s in solvers)):
        raise ValueError(f"{where}: bench.solvers: must be an array of solver names")
    limits: dict[str, dict[str, int]] = {}
    for solver, raw in _table(bench.get("limits", {}), where, "bench.limits").items():
        table = _table(raw, where, f"bench.limits.{solver}")
        for key, value in table.items():
            if key not in _LIMIT_KEYS:
                raise ValueError(f"{where}: bench.limits.{solver}.{key}: unknown key "
                                 f"(allowed: {', '.join(sorted(_LIMIT_KEYS))})")
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{where}: bench.limits.{solver}.{key}: must be a whole "
                                 f"number >= 1, got {value!r}")
        limits[solver] = dict(table)
    options = {solver: dict(_table(raw, where, f"bench.options.{solver}"))
               for solver, raw in _table(bench.get("options", {}), where, "bench.options").items()}
    _check_solvers(where, solvers or [], limits, options)

    if only is not None:
        files = [only]
    else:
        found = {p for g in globs for p in root.glob(g)
                 if p.is_file() and p.name != MANIFEST and not _bench_output(p)}
        files = sorted(found)
    instances = []
    for file in files:
        relative = file.relative_to(root).as_posix()
        try:
            scenario = load_scenario(file)
        except ScenarioError as exc:
            if only is not None:
                raise  # the one file asked for: plain bad input
            # One broken file in a folder must not cost the sweep: its runs are error rows.
            instances.append(Instance(suite=name, name=relative, path=file.resolve(),
                                      n_uavs=0, n_targets=0, problem=str(exc)))
            continue
        instances.append(Instance(suite=name, name=relative, path=file.resolve(),
                                  n_uavs=len(scenario.uavs), n_targets=len(scenario.targets)))
    return Suite(name=name, root=root, instances=tuple(instances),
                 solvers=tuple(solvers) if solvers is not None else None, limits=limits,
                 options=options, description=description,
                 manifest=manifest if manifest.is_file() else None)


def _check_solvers(where: str, solvers: list[str], limits: Mapping[str, Any],
                   options: Mapping[str, Mapping[str, Any]]) -> None:
    """Every solver the manifest names is registered, and its options are ones it takes
    (checked up front, for solvers this sweep runs or not)."""
    named = [*((f"bench.solvers[{k}]", s) for k, s in enumerate(solvers)),
             *((f"bench.limits.{s}", s) for s in limits),
             *((f"bench.options.{s}", s) for s in options)]
    for field_name, solver in named:
        try:
            entry = ALLOCATORS.get(solver)
            if solver in options and field_name.startswith("bench.options."):
                entry.check_options(options[solver])
        except ValueError as exc:
            raise ValueError(f"{where}: {field_name}: {exc}") from None


def _bench_output(path: Path) -> bool:
    return path.name in BENCH_FILES and (path.parent / BENCH_LOG).is_file()


def _known_keys(table: Mapping[str, Any], where: str, table_name: str) -> None:
    allowed = _MANIFEST_KEYS[table_name]
    for key in table:
        if key not in allowed:
            field_name = f"{table_name}.{key}" if table_name else key
            raise ValueError(f"{where}: {field_name}: unknown key "
                             f"(allowed: {', '.join(sorted(allowed))})")


def _table(value: Any, where: str, field_name: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ValueError(f"{where}: {field_name}: must be a table")
    return value
