"""Registries of allocators, estimators and coalition planners, each entry with its capabilities.

Built-in solvers register exactly as user ones do, and no other layer tests a solver's name:
the pipeline, the size limits and the bench ask the registration what the solver can do.

Plugins are found in three ways: entry points of the groups ``missionopt.allocators``,
``missionopt.estimators`` and ``missionopt.planners`` (loaded the first time a name is not
found, in the CLI and in every bench worker alike), a module imported with
:func:`load_plugin` (``--plugin module`` on the command line), or a registration in the
user's own code. An entry point's name is the solver's name; its object is either the solver
(a function or factory, registered under that name with default capabilities unless importing
it registered it already) or a module that registers its solvers when imported.
"""

from __future__ import annotations

import importlib
import inspect
import math
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import MISSING, dataclass, field, fields, is_dataclass
from importlib.metadata import entry_points
from typing import Any

KINDS = ("allocator", "estimator", "planner")
ENTRY_POINT_GROUPS = {kind: f"missionopt.{kind}s" for kind in KINDS}
# Parameters every solver of a kind takes from the pipeline itself: not user options.
_COMMON = {"allocator": {"problem", "seed", "budget", "feedback", "legs"},
           "estimator": {"name", "budget"}, "planner": {"name"}}
_SCALARS = (bool, int, float, str)
_NULL_WORDS = {"none", "null"}
_TRUE_WORDS, _FALSE_WORDS = {"true", "yes", "on", "1"}, {"false", "no", "off", "0"}


# Model features beyond the paper's an allocator may honour (Registration.honours).
ALL_FEATURES = ("earliest", "latest", "service", "precedence", "forbid", "require",
                "max_coalition", "max_targets", "custom")


class OptionValueError(ValueError):
    """A solver option of the right type with a value the solver refuses (its schema checks
    the type only; the range is the solver's): bad input, like a bad flag value."""


@dataclass(frozen=True)
class Size:
    """What the limits measure: UAVs, targets and distinct minimum turning radii."""

    uavs: int
    targets: int
    radii: int = 1


@dataclass(frozen=True)
class SizeLimit:
    """``measure(size) <= limit``, described as ``what`` in messages."""

    what: str
    measure: Callable[[Size], int]
    limit: int
    advice: str = ""


@dataclass(frozen=True)
class Option:
    """One solver option: its name, type (``bool``, ``int``, ``float``, ``str``, a tuple of
    them, or ``object`` for values only Python can pass), default and documentation;
    ``nullable`` when None is allowed, ``choices`` when only those values are."""

    name: str
    type: Any
    default: Any = None
    doc: str = ""
    nullable: bool = False
    choices: tuple[Any, ...] | None = None

    def help_line(self) -> str:
        """The option as ``--help`` of a solver shows it: name, type, default, choices, doc."""
        default: Any = self.default
        if default is None or isinstance(default, bool):
            default = str(default).lower()
        elif isinstance(default, tuple):
            default = ",".join(map(str, default))
        choices = "" if self.choices is None else f", one of {', '.join(map(str, self.choices))}"
        line = f"{self.name} ({self.type_name}, default {default}{choices})"
        return f"{line}: {self.doc}" if self.doc else line

    @property
    def type_name(self) -> str:
        if isinstance(self.type, tuple):
            name = "(" + ", ".join(t.__name__ for t in self.type) + ")"
        else:
            name = getattr(self.type, "__name__", str(self.type))
        return f"{name} or none" if self.nullable else name

    def parse(self, text: str) -> Any:
        """The option's value from command-line text; ValueError (one line) when it is not
        of the option's type."""
        word = text.strip().lower()
        if self.nullable and word in _NULL_WORDS:
            return None
        if isinstance(self.type, tuple):
            parts = [p for p in text.split(",") if p.strip()]
            if len(parts) != len(self.type):
                raise ValueError(f"needs {len(self.type)} comma-separated values, got {text!r}")
            return tuple(_parse_scalar(t, p) for t, p in zip(self.type, parts, strict=True))
        if self.type is object:
            raise ValueError("can only be set from Python")
        return self._allowed(_parse_scalar(self.type, text))

    def _allowed(self, value: Any) -> Any:
        if self.choices is not None and value not in self.choices:
            raise ValueError(f"must be one of {', '.join(map(str, self.choices))}, "
                             f"got {value!r}")
        return value

    def check(self, value: Any) -> Any:
        """``value`` if it has the option's type (an int for a float is converted);
        ValueError otherwise."""
        if value is None:
            if self.nullable or self.default is None:
                return None
            raise ValueError("must not be none")
        if self.type is object:
            return value
        if isinstance(self.type, tuple):
            if not isinstance(value, list | tuple) or len(value) != len(self.type):
                raise ValueError(f"must be {len(self.type)} values, got {value!r}")
            return tuple(_check_scalar(t, v) for t, v in zip(self.type, value, strict=True))
        return self._allowed(_check_scalar(self.type, value))


def _parse_scalar(kind: type, text: str) -> Any:
    word = text.strip()
    if kind is bool:
        if word.lower() in _TRUE_WORDS:
            return True
        if word.lower() in _FALSE_WORDS:
            return False
        raise ValueError(f"not true or false: {text!r}")
    if kind is str:
        return text
    try:
        value = kind(word)
    except ValueError:
        raise ValueError(f"not {'a whole number' if kind is int else 'a number'}: "
                         f"{text!r}") from None
    if kind is float and not math.isfinite(value):
        raise ValueError(f"not a finite number: {text!r}")
    return value


def _check_scalar(kind: type, value: Any) -> Any:
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if kind is int and isinstance(value, bool):
        raise ValueError(f"must be int, got {value!r}")
    if not isinstance(value, kind):
        raise ValueError(f"must be {kind.__name__}, got {value!r}")
    return value


@dataclass(frozen=True)
class RoundHook:
    """How an allocator takes the coalition planner's hook (Algorithm 1, line 12): called as
    ``feedback(target, coalition, previous)`` after a round allocates ``target``, it returns the
    members' planned leg lengths into it (:class:`missionopt.allocation.RoundFeedback`).

    ``every_round``: every target is allocated by a round that calls the hook, as in
    Algorithm 1; the pipeline then enforces the solve's budget through the hook (the
    allocator gets no time limit of its own) and scores the plan on the legs its rounds used.
    False: the hook plans only part of the work (lns plans its start this way, then searches
    on), so the allocator gets a time limit like any other. ``legs_on_demand``: it also takes
    ``legs=`` (a :class:`missionopt.legs.LegsOnDemand`) and fetches only the legs its rounds
    read; only with ``every_round``, since the plan is scored on the legs the rounds fetched.
    """

    every_round: bool = True
    legs_on_demand: bool = False


@dataclass(frozen=True)
class Registration:
    """A registered solver and what it can do.

    Allocators: ``hook`` (a :class:`RoundHook`: it takes the coalition planner's hook, and
    how; None: it takes none, and is never passed one). Estimators: ``table`` (a function
    scenario -> LegTable that needs no geometry: no world, no clearance check, no
    re-estimation from arrival headings), ``time_budget`` (takes a ``budget``, a
    :class:`missionopt.budget.Budget`, the solve's estimate share), ``freespace`` (takes a
    bool ``freespace=``, which the pipeline sets, unless the options do, to whether the solve
    uses fast legs: answer legs from the free-space table). Planners: ``backup`` (the planner
    tried when this one finds no flyable paths; None: none). Every kind: ``limits`` (documented
    size limits, checked before work starts), ``options`` (the schema of its keyword options,
    each :class:`Option` with its documentation; None when undeclared, then options are
    passed through unchecked) and ``validate`` (checks option values without running, raising
    :class:`OptionValueError` for a value the solver refuses, so that the pipeline and the
    bench refuse it up front). Allocators: ``honours``, the model features beyond the paper's
    it honours (``earliest``, ``latest``, ``service``, the rule kinds ``precedence``,
    ``forbid``, ``require``, ``max_coalition``, ``max_targets``, and ``custom`` for rules of a
    user's own class); a model with any other feature is refused before it starts
    (:data:`ALL_FEATURES` honours all of them); ``fallback``, the allocator whose plan the
    pipeline takes when this one stops at its time limit without a feasible plan (None: none
    is tried).

    The capabilities are checked here, once: an impossible one is a ValueError (one line)
    naming the solver.
    """

    kind: str
    name: str
    factory: Callable[..., Any]
    doc: str = ""
    options: tuple[Option, ...] | None = None
    limits: tuple[SizeLimit, ...] = ()
    hook: RoundHook | None = None
    table: Callable[..., Any] | None = None
    time_budget: bool = False
    freespace: bool = False
    backup: str | None = None
    honours: frozenset[str] = frozenset()
    fallback: str | None = None
    validate: Callable[[Mapping[str, Any]], None] | None = None

    def __post_init__(self) -> None:
        unknown = set(self.honours) - set(ALL_FEATURES)
        if isinstance(self.honours, str) or unknown:
            raise ValueError(f"{self.kind} {self.name!r}: honours lists model features "
                             f"({', '.join(ALL_FEATURES)}), got {self.honours!r}")
        object.__setattr__(self, "honours", frozenset(self.honours))
        if self.hook is not None:
            self._check_hook(self.hook)
        if self.freespace and (self.kind != "estimator" or not _takes(self.factory,
                                                                      "freespace")):
            raise ValueError(f"{self.kind} {self.name!r}: freespace=True needs an estimator "
                             "whose function takes freespace=")

    def _check_hook(self, hook: Any) -> None:
        """The round hook's invariants: an allocator's, a RoundHook, legs on demand only
        with every round, and a factory that takes what the pipeline will pass it."""
        where = f"{self.kind} {self.name!r}"
        if self.kind != "allocator":
            raise ValueError(f"{where}: only an allocator takes a round hook")
        if not isinstance(hook, RoundHook) or not all(
                isinstance(flag, bool) for flag in (hook.every_round, hook.legs_on_demand)):
            raise ValueError(f"{where}: hook must be a RoundHook(every_round=bool, "
                             f"legs_on_demand=bool), got {hook!r}")
        if hook.legs_on_demand and not hook.every_round:
            raise ValueError(f"{where}: RoundHook(legs_on_demand=True) needs every_round=True "
                             "(its plan is scored on the legs its rounds fetched)")
        wanted = ["feedback"] + (["legs"] if hook.legs_on_demand else [])
        missing = [name for name in wanted if not _takes(self.factory, name)]
        if missing:
            raise ValueError(f"{where}: its hook needs the function to take "
                             f"{' and '.join(f'{n}=' for n in missing)}")

    def option(self, name: str) -> Option | None:
        return next((o for o in self.options or () if o.name == name), None)

    def check_options(self, options: Mapping[str, Any]) -> dict[str, Any]:
        """The options validated against the schema and the solver's ``validate``;
        OptionValueError naming the solver and the option for an unknown key or a bad
        value."""
        checked = dict(options)
        if self.options is not None:
            for key, value in options.items():
                option = self.option(key)
                if option is None:
                    raise OptionValueError(f"{self.kind} {self.name!r} has no option {key!r} "
                                           f"(options: {self.option_names()})")
                try:
                    checked[key] = option.check(value)
                except ValueError as exc:
                    raise OptionValueError(f"{self.kind} {self.name!r} option {key!r}: "
                                           f"{exc}") from None
        if self.validate is not None:
            try:
                self.validate(checked)
            except ValueError as exc:
                text = str(exc).removeprefix(f"{self.name}: ")
                raise OptionValueError(f"{self.kind} {self.name!r}: {text}") from None
        return checked

    def parse_option(self, key: str, text: str) -> Any:
        """``key=text`` from the command line, typed by the schema (a literal without one)."""
        if self.options is None:
            return _literal(text)
        option = self.option(key)
        if option is None:
            raise OptionValueError(f"{self.kind} {self.name!r} has no option {key!r} "
                                   f"(options: {self.option_names()})")
        try:
            return option.parse(text)
        except ValueError as exc:
            raise OptionValueError(f"{self.kind} {self.name!r} option {key!r} "
                                   f"({option.type_name}): {exc}") from None

    def option_names(self) -> str:
        return ", ".join(o.name for o in self.options or ()) or "none"


def _literal(text: str) -> Any:
    """An undeclared option's value: a bool, int or float when it reads as one, else text."""
    word = text.strip().lower()
    if word in _NULL_WORDS:
        return None
    if word in ("true", "false"):
        return word == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            continue
    return text


def options_from(target: Callable[..., Any], kind: str, docs: Mapping[str, str] | None = None
                 ) -> tuple[Option, ...] | None:
    """The options schema read off a function's keyword parameters or a dataclass's fields
    (their annotations and defaults), each documented by ``docs`` (option name -> text; a
    name there that is no option is a ValueError); None when it takes ``**options``
    (undeclared)."""
    docs = dict(docs or {})
    skip = _COMMON[kind]
    try:
        hints = typing.get_type_hints(target.__init__ if inspect.isclass(target)
                                      and not is_dataclass(target) else target)
    except (NameError, TypeError):
        hints = {}
    found: list[tuple[str, Any]] = []
    if is_dataclass(target):
        found = [(f.name, None if f.default is MISSING else f.default)
                 for f in fields(target) if f.name not in skip and f.init]
    else:
        for p in inspect.signature(target).parameters.values():
            if p.kind is p.VAR_KEYWORD:
                if docs:
                    raise ValueError(f"{getattr(target, '__name__', target)} takes **options: "
                                     "its documented options need a schema of Option(...)s")
                return None
            if p.name in skip or p.kind in (p.VAR_POSITIONAL, p.POSITIONAL_ONLY):
                continue
            found.append((p.name, None if p.default is p.empty else p.default))
    stray = sorted(set(docs) - {name for name, _ in found})
    if stray:
        raise ValueError(f"{getattr(target, '__name__', target)}: documented options "
                         f"{', '.join(stray)} are not among its options "
                         f"({', '.join(name for name, _ in found) or 'none'})")
    return tuple(_option(name, hints.get(name, Any), default, docs.get(name, ""))
                 for name, default in found)


def _option(name: str, hint: Any, default: Any, doc: str) -> Option:
    args = typing.get_args(hint)
    nullable = False
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        rest = [a for a in args if a is not type(None)]
        nullable = len(rest) < len(args)
        hint = rest[0] if len(rest) == 1 else object
        args = typing.get_args(hint)
    if typing.get_origin(hint) is tuple and args and all(a in _SCALARS for a in args):
        kind: Any = tuple(args)
    elif hint in _SCALARS:
        kind = hint
    else:
        kind = object
    return Option(name, kind, default, doc, nullable)


@dataclass
class Registry:
    """Solvers of one kind by name, each a :class:`Registration`. ``builtin`` maps built-in
    names to the modules that register them when imported (imported on first use, so a solve
    loads only what it runs)."""

    kind: str
    builtin: Mapping[str, str]
    entries: dict[str, Registration] = field(default_factory=dict)
    _entry_points_loaded: bool = False
    _replaced: set[str] = field(default_factory=set)  # built-in names a plugin replaced

    def register(self, name: str, factory: Callable[..., Any], *, replace: bool = False,
                 **capabilities: Any) -> Registration:
        """Register ``factory`` as ``name``. A built-in name is refused unless ``replace``
        (a plugin must mean to replace the built-in solver). ``options`` is a sequence of
        :class:`Option`, or a mapping option name -> documentation whose types and defaults
        are read off the factory's keyword parameters (the default: read off them,
        undocumented)."""
        if not isinstance(name, str) or not name.strip():
            raise TypeError(_bad_name(self.kind, name))
        if not callable(factory):
            raise TypeError(f"{self.kind} {name!r}: the registered object must be callable "
                            f"(a function or factory), got {type(factory).__name__}")
        known = {f.name for f in fields(Registration)} - {"kind", "name", "factory"}
        unknown = sorted(set(capabilities) - known)
        if unknown:
            raise ValueError(f"{self.kind} {name!r}: unknown capabilit"
                             f"{'ies' if len(unknown) > 1 else 'y'} {', '.join(unknown)} "
                             f"(known: {', '.join(sorted(known))})")
        own_module = getattr(factory, "__module__", None) == self.builtin.get(name)
        if name in self.builtin and not own_module and not replace:
            raise ValueError(f"{self.kind} {name!r} is built in; register under another name, "
                             "or pass replace=True to replace the built-in one")
        if own_module and name in self._replaced and not replace:
            return self.entries[name]  # the built-in imported after its replacement
        options = capabilities.pop("options", {})
        if isinstance(options, Mapping):  # the docs of the options read off the factory
            options = options_from(factory, self.kind, options)
        elif options is not None:
            options = tuple(options)
        capabilities["limits"] = tuple(capabilities.get("limits", ()))
        doc = capabilities.pop("doc", None)
        if doc is None:
            doc = (inspect.getdoc(factory) or "").split("\n\n")[0].replace("\n", " ")
        entry = Registration(self.kind, name, factory, doc, options, **capabilities)
        if replace and name in self.builtin:
            self._replaced.add(name)
        self.entries[name] = entry
        return entry

    def get(self, name: str) -> Registration:
        """The registration of ``name``; ValueError (one line, listing the known names) when
        neither a built-in, a registration nor an entry point provides it."""
        if name not in self.entries and name in self.builtin:
            importlib.import_module(self.builtin[name])
        if name not in self.entries:
            self.load_entry_points(name)
        if name not in self.entries:
            # A plugin module may register names of its own; a broken other plugin does not
            # stand in the way (it is reported when its own name is asked for).
            self.load_entry_points(skip_broken=True)
        try:
            return self.entries[name]
        except KeyError:
            raise ValueError(f"unknown {self.kind} {name!r} (known: "
                             f"{', '.join(self.names())}; a plugin's solvers need their module "
                             "imported first: --plugin MODULE, or load_plugin in Python)"
                             ) from None

    def names(self) -> list[str]:
        """Registered names, the built-ins present and the plugins' entry points."""
        names = set(self.entries)
        names |= {n for n, module in self.builtin.items() if _findable(module)}
        names |= {ep.name for ep in entry_points(group=ENTRY_POINT_GROUPS[self.kind])}
        return sorted(names)

    def load_entry_points(self, wanted: str | None = None, skip_broken: bool = False) -> None:
        """Load this kind's plugin entry points: those named ``wanted``, or all of them. A
        plugin that cannot be loaded is a ValueError naming its entry point (skipped with
        ``skip_broken``)."""
        if wanted is None and self._entry_points_loaded:
            return
        for ep in entry_points(group=ENTRY_POINT_GROUPS[self.kind]):
            if ep.name in self.entries or (wanted is not None and ep.name != wanted):
                continue
            try:
                self._load_entry_point(ep)
            except ValueError:
                if not skip_broken:
                    raise
        self._entry_points_loaded = self._entry_points_loaded or wanted is None

    def _load_entry_point(self, ep: Any) -> None:
        where = f"{self.kind} plugin {ep.name!r} ({ep.value}) from entry point group {ep.group}"
        try:
            loaded = ep.load()
        except SystemExit as exc:
            raise ValueError(f"cannot load {where}: it called sys.exit({exc.code!r}) on "
                             "import") from None
        except Exception as exc:
            raise ValueError(f"cannot load {where}: {type(exc).__name__}: {exc}") from None
        if ep.name in self.entries or isinstance(loaded, types.ModuleType):
            return  # importing it registered the solvers (or this one was already)
        if not callable(loaded):
            raise ValueError(f"cannot load {where}: it names a {type(loaded).__name__}, "
                             "neither a solver (a function or factory) nor a module")
        try:
            self.register(ep.name, loaded)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"cannot load {where}: {exc}") from None


def _bad_name(kind: str, name: Any) -> str:
    return (f"the name of a solver ({kind}) must be a non-empty str, got "
            f"{type(name).__name__} {name!r:.40}")


def _takes(factory: Callable[..., Any], name: str) -> bool:
    """``factory`` accepts the keyword argument ``name`` (by name or through ``**kwargs``)."""
    try:
        parameters = inspect.signature(factory).parameters.values()
    except (TypeError, ValueError):  # no signature to read (a builtin): trust it
        return True
    return any(p.kind is p.VAR_KEYWORD or (p.name == name and p.kind in (
        p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)) for p in parameters)


def _findable(module: str) -> bool:
    import importlib.util

    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


ALLOCATORS = Registry("allocator", {
    name: f"missionopt.allocation.{module}" for name, module in {
        "negotiation": "negotiation", "negotiation-dist": "negotiation_dist", "brute": "brute",
        "milp": "milp", "milp-cg": "milp_cg", "pso": "pso", "welfare": "welfare", "lns": "lns",
        "cbba": "cbba"}.items()})
ESTIMATORS = Registry("estimator", {
    "straight": "missionopt.paths.estimators", "visgraph": "missionopt.paths.estimators",
    "ph-pso": "missionopt.paths.estimators", "ph-ipopt": "missionopt.paths.nlp"})
PLANNERS = Registry("planner", {"cpso": "missionopt.paths.cpso",
                                "ipopt": "missionopt.paths.ipopt"})
REGISTRIES = {"allocator": ALLOCATORS, "estimator": ESTIMATORS, "planner": PLANNERS}
NO_PLANNER = "none"  # --planner none: score on estimated legs, plan no paths


def registrar(registry: Registry, name: str, factory: Callable[..., Any] | None,
              capabilities: dict[str, Any]) -> Any:
    """``register_x(name, **caps)(factory)`` (decorator form) or ``register_x(name, factory,
    **caps)``; both return the factory. The name is checked at once, in both forms."""
    if not isinstance(name, str) or not name.strip():
        raise TypeError(_bad_name(registry.kind, name))
    if factory is not None:
        registry.register(name, factory, **capabilities)
        return factory

    def decorate(fn: Callable[..., Any]) -> Callable[..., Any]:
        registry.register(name, fn, **capabilities)
        return fn

    return decorate


def load_plugin(module: str) -> None:
    """Import ``module`` (on ``sys.path``) so that it registers its solvers; ValueError (one
    line) when it cannot be imported."""
    try:
        importlib.import_module(module)
    except SystemExit as exc:
        raise ValueError(f"cannot import plugin {module!r}: it called sys.exit({exc.code!r}) "
                         "on import") from None
    except Exception as exc:
        raise ValueError(f"cannot import plugin {module!r}: {type(exc).__name__}: {exc}"
                         ) from None


def planner_registration(name: str) -> Registration | None:
    """The planner registered as ``name``; None for ``none`` (no planning)."""
    return None if name == NO_PLANNER else PLANNERS.get(name)


def backup_planner(name: str) -> str | None:
    """The planner tried when planner ``name`` finds no flyable paths: its registration's
    ``backup`` (None when it declares none, names itself, or ``name`` is ``none``);
    ValueError (one line) when that backup is no known planner."""
    entry = planner_registration(name)
    if entry is None or entry.backup in (None, name):
        return None
    try:
        PLANNERS.get(entry.backup)
    except ValueError:
        raise ValueError(f"planner {name!r} declares backup planner {entry.backup!r}, which "
                         f"is not registered (known: {', '.join(PLANNERS.names())})") from None
    return entry.backup
