"""The registry of measurement methods: what each declares, and the lists derived from it.

A method is a :class:`MethodSpec` held by the module-level ``METHOD`` of one module of
this package. The registry finds those modules itself (every module of the package with
a ``METHOD``), on first use, so a new method is one new file. Everything that lists
methods (the report's ``methods``, the history, the pipeline's progress, the dashboard's
palette and words, the research table, the FHIR export, the research page) asks this
registry at the time it lists them, so a method registered by :func:`register` (a test's)
appears everywhere at once.

This module imports no method and not what a method is given or returns
(:mod:`.context`, which the report schema sits below): the report schema asks it which
methods exist. A :class:`MethodSpec` is generic in the context its callables take and the
run they return; :data:`app.analysis.methods.context.Method` names the analysis's own.
"""
from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, Any, Generic, Literal, TypeVar

from pydantic import AfterValidator

if TYPE_CHECKING:  # pragma: no cover
    from app.analysis.recording import Recording

#: A line dash: Plotly's names (``solid``, ``dot``, ``dash``, ``longdash``, ``dashdot``,
#: ``longdashdot``) or a dash length list in pixels (``"5px,10px,2px,2px"``).
Dash = str
#: The Okabe-Ito colours a method may draw with (black is the figures' ink, sky blue the
#: second session of a comparison beside the clinical method's blue and the band's shade;
#: ``app.dashboard.palette`` holds the values).
Colour = Literal["orange", "bluish_green", "yellow", "blue", "vermillion", "reddish_purple"]


@dataclass(frozen=True)
class Stage:
    """One progress stage: its stored name, what the dashboard says while it runs, and
    its share of the whole progress bar (percent points; the shares are scaled to 100)."""

    name: str
    words: str
    share_pct: float


#: Reading the bundle (before any method): the first stage of every analysis.
DECODE = Stage("decode", "decoding the video", 10.0)

#: What a method's ``run`` and ``applies`` are given (the analysis's ``SessionContext``).
Ctx = TypeVar("Ctx")
#: What a method's ``run`` returns (the analysis's ``MethodRun``).
Run = TypeVar("Run")


@dataclass(frozen=True)
class MethodSpec(Generic[Ctx, Run]):
    """What a measurement method declares.

    ``order``: where it is listed and drawn (report, store, history, exports, figures);
    ``run_order``: when it runs (a method runs after those it reads from the context).
    ``applies``: whether it runs on a session, asked with the context of the methods
    that ran before it (``None``: every session, and then every report holds it).
    ``check``: raises :class:`~app.analysis.errors.InvalidRecording` when the method's
    part of a recording is invalid (asked before any method runs).
    ``run``: the method on one session (its run's ``result`` ``None`` when it could not
    give one after all: the run's warnings say why).
    ``colour``, ``dash`` and ``symbol``: its own, on every figure (no two methods share
    one); ``faint``: drawn behind the others (a baseline read beside the clinical one).
    ``clinical``: the method the clinical summary, trends and verdicts are read from;
    ``reference``: the ground truth the others are compared against; ``skeleton``: the
    body tracking's own wrist (the track of an alignment stored without its reference);
    ``research_only``: on a session's report and in research exports, kept out of the
    clinicians' trends.
    """

    name: str
    label: str
    short: str
    order: int
    run_order: int
    colour: Colour
    dash: Dash
    symbol: str
    fhir_text: str
    fhir_device: str
    run: Callable[[Ctx], Run]
    applies: Callable[[Ctx], bool] | None = None
    check: Callable[[Recording], None] | None = None
    stages: tuple[Stage, ...] = ()
    legend: str | None = None
    faint: bool = False
    clinical: bool = False
    reference: bool = False
    skeleton: bool = False
    research_only: bool = False

    @property
    def required(self) -> bool:
        """Every report holds this method (it applies to every session)."""
        return self.applies is None

    @property
    def legend_label(self) -> str:
        """The name in figure legends (the short name unless the method says otherwise)."""
        return self.legend or self.short


_registered: dict[str, MethodSpec[Any, Any]] = {}
_loaded = False


def _load() -> None:
    """Register the ``METHOD`` of every module of this package (once)."""
    global _loaded
    if _loaded:
        return
    _loaded = True
    package = importlib.import_module(__package__ or "app.analysis.methods")
    for info in pkgutil.iter_modules(package.__path__):
        module = importlib.import_module(f"{package.__name__}.{info.name}")
        spec = getattr(module, "METHOD", None)
        if isinstance(spec, MethodSpec):
            register(spec)


def register(spec: MethodSpec[Any, Any]) -> None:
    """Add a method. Raises ``ValueError`` when its name, colour, dash or symbol is
    another method's."""
    for other in _registered.values():
        for what in ("name", "colour", "dash", "symbol"):
            if getattr(other, what) == getattr(spec, what):
                raise ValueError(f"method {spec.name!r} has the {what} of {other.name!r}: "
                                 f"{getattr(spec, what)!r}")
    _registered[spec.name] = spec


def unregister(name: str) -> None:
    """Remove a method added by :func:`register` (a test's, when the test ends)."""
    _registered.pop(name, None)


def registered() -> tuple[MethodSpec[Any, Any], ...]:
    """Every method, in listing order."""
    _load()
    return tuple(sorted(_registered.values(), key=lambda m: (m.order, m.name)))


def names() -> tuple[str, ...]:
    """Every method's name, in listing order."""
    return tuple(m.name for m in registered())


def in_run_order() -> tuple[MethodSpec[Any, Any], ...]:
    """Every method, in the order an analysis runs them."""
    return tuple(sorted(registered(), key=lambda m: (m.run_order, m.name)))


def spec(name: str) -> MethodSpec[Any, Any]:
    """The method called ``name``; ``KeyError`` when there is none."""
    _load()
    return _registered[name]


def _only(flag: str) -> MethodSpec[Any, Any]:
    found = [m for m in registered() if getattr(m, flag)]
    if len(found) != 1:
        raise RuntimeError(f"exactly one method must be {flag}, found {[m.name for m in found]}")
    return found[0]


def clinical() -> MethodSpec[Any, Any]:
    """The method the clinical summary, trends and verdicts are read from."""
    return _only("clinical")


def reference() -> MethodSpec[Any, Any]:
    """The ground truth other methods are compared against."""
    return _only("reference")


def skeleton() -> MethodSpec[Any, Any]:
    """The body tracking's own wrist (the track alignments were once found on)."""
    return _only("skeleton")


def research_only() -> tuple[str, ...]:
    """The methods kept out of the clinicians' trends."""
    return tuple(m.name for m in registered() if m.research_only)


def analysis_stages() -> tuple[Stage, ...]:
    """The progress stages of an analysis in the order they happen: :data:`DECODE`,
    then every method's, in run order."""
    stages: dict[str, Stage] = {DECODE.name: DECODE}
    for m in in_run_order():
        for stage in m.stages:
            stages.setdefault(stage.name, stage)
    return tuple(stages.values())


T = TypeVar("T")


def by_method(data: Mapping[str, Any], fill: Callable[[MethodSpec[Any, Any]], Any]
              ) -> dict[str, Any]:
    """``data`` keyed by every method in listing order, ``fill(method)`` where it has no
    entry. Raises ``ValueError`` for a key that names no method."""
    known = names()
    unknown = [k for k in data if k not in known]
    if unknown:
        raise ValueError(f"no such method: {', '.join(map(repr, unknown))} "
                         f"(methods: {', '.join(known)})")
    return {m.name: data[m.name] if m.name in data else fill(m) for m in registered()}


class ByMethod(Mapping[str, T]):
    """A read-only mapping from every method's name to ``value(method)``, read from the
    registry at each access (so a method registered later is in it)."""

    def __init__(self, value: Callable[[MethodSpec[Any, Any]], T]) -> None:
        self._value = value

    def __getitem__(self, name: str) -> T:
        return self._value(spec(name))

    def __iter__(self) -> Iterator[str]:
        return iter(names())

    def __len__(self) -> int:
        return len(names())


def _known(name: str) -> str:
    if name not in names():
        raise ValueError(f"no such method: {name!r} (methods: {', '.join(names())})")
    return name


#: A method's name, validated against the registry.
MethodName = Annotated[str, AfterValidator(_known)]
