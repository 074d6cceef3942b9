"""Load plugins, collect what they register, and build the objects the analysis runs.

:func:`get_plugin_manager` is the only way in. It returns a fresh :class:`PluginHost`
every call (no module-global manager, no work at import time), so tests build their
own with ``load_entrypoints=False`` and hand it plugin objects.

Loading is per plugin and never lets one plugin stop the others (as conda does, and
unlike ``pm.load_setuptools_entrypoints`` or a bare ``pm.hook.x()``, which stop at the
first exception). Each problem becomes a :class:`PluginFailure` (the records are in
:mod:`monitor.plugin_records`, re-exported here) with a stage:

``import``    the entry point's module could not be imported;
``validate``  pluggy rejected the plugin (bad hook arguments, a misspelt hook name,
              a clashing plugin name); a plugin that fails validation is not used at
              all: half a plugin is harder to reason about than none;
``register``  a registration hookimpl raised or passed a bad spec (that hookimpl's
              contributions are dropped, the plugin's other hooks still count), or a
              contribution's name was already taken (the first provider is kept);
``build``     a factory raised something other than :class:`ConfigError`;
``run``       a built object raised (or returned the wrong type) when called.

Order, which decides who keeps a duplicate name: the host's own entry points
(distribution ``mpm-monitor``), then the other entry points by distribution and
entry-point name, then the objects passed as ``plugins``. A third-party plugin
therefore cannot silently shadow a built-in.

Runtime contract. ``build_detector`` / ``build_updater`` / ``build_excitation_check``
return the guarded wrappers of :mod:`monitor.guard` (re-exported here, with
:class:`PluginRunError`): a failing call is recorded (stage ``run``) and re-raised as
one :class:`PluginRunError`, which the caller catches as a :class:`PluginError`.
"""

from __future__ import annotations

import difflib
import importlib.metadata
import logging
import sys
import types
from collections import Counter, deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar

import pluggy

from monitor.errors import ConfigError, PluginError
from monitor.guard import (
    GuardedDetector,
    GuardedExcitationCheck,
    GuardedUpdater,
    PluginRunError,
    _error_text,
    _Guard,
)
from monitor.hookspecs import PROJECT, MpmSpecs
from monitor.plugin_records import (
    KINDS,
    Kind,
    PluginFailure,
    PluginInfo,
    PluginSource,
    Spec,
    Stage,
)
from monitor.types import (
    Detector,
    DetectorSpec,
    ExcitationCheck,
    ExcitationCheckSpec,
    Updater,
    UpdaterSpec,
)

__all__ = [
    "KINDS",
    "GuardedDetector",
    "GuardedExcitationCheck",
    "GuardedUpdater",
    "Kind",
    "PluginFailure",
    "PluginHost",
    "PluginInfo",
    "PluginRunError",
    "PluginSource",
    "Stage",
    "get_plugin_manager",
]

_log = logging.getLogger(__name__)

S = TypeVar("S", ExcitationCheckSpec, DetectorSpec, UpdaterSpec)
G = TypeVar("G", bound=_Guard)

HOST_DISTRIBUTION = "mpm-monitor"
MAX_RUN_FAILURES = 200
"""Run-time failures kept in :attr:`PluginHost.failures` (oldest dropped; all counted)."""


@dataclass
class _Plugin:
    source: PluginSource
    obj: object = None
    loaded: bool = False
    contributions: dict[Kind, list[str]] = field(default_factory=dict)


def _module_of(obj: object) -> tuple[str | None, str | None]:
    name = getattr(obj, "__name__", None) if isinstance(obj, types.ModuleType) else None
    name = name or getattr(type(obj), "__module__", None)
    module = sys.modules.get(name) if name else None
    return name, getattr(module, "__file__", None)


class PluginHost:
    """The loaded plugins, their contributions by name, and the failures met on the way.

    Build it with :func:`get_plugin_manager`. ``plugin_manager`` is the underlying
    :class:`pluggy.PluginManager`, for future event hooks and introspection.
    """

    def __init__(self) -> None:
        self.plugin_manager = pluggy.PluginManager(PROJECT)
        self.plugin_manager.add_hookspecs(MpmSpecs)
        self._plugins: dict[str, _Plugin] = {}
        self._specs: dict[Kind, dict[str, tuple[Spec, PluginSource]]] = {k: {} for k in KINDS}
        self._load_failures: list[PluginFailure] = []
        self._run_failures: deque[PluginFailure] = deque(maxlen=MAX_RUN_FAILURES)
        self.run_failure_counts: Counter[str] = Counter()
        """Every run-time failure counted by ``"<kind>:<name>"``, including dropped ones."""

    # -- read side ---------------------------------------------------------------

    @property
    def excitation_checks(self) -> dict[str, ExcitationCheckSpec]:
        return self._named("excitation_check", ExcitationCheckSpec)

    @property
    def detectors(self) -> dict[str, DetectorSpec]:
        return self._named("detector", DetectorSpec)

    @property
    def updaters(self) -> dict[str, UpdaterSpec]:
        return self._named("updater", UpdaterSpec)

    def _named(self, kind: Kind, spec_type: type[S]) -> dict[str, S]:
        return {n: s for n, (s, _) in self._specs[kind].items() if isinstance(s, spec_type)}

    @property
    def failures(self) -> list[PluginFailure]:
        """Load-time failures in the order met, then the most recent run-time ones."""
        return [*self._load_failures, *self._run_failures]

    def source_of(self, kind: Kind, name: str) -> PluginSource:
        """The plugin (distribution, version, module) that provided contribution ``name``."""
        return self._lookup(kind, name)[1]

    def plugins_info(self) -> list[PluginInfo]:
        """Every plugin seen, loaded or not, in load order."""
        return [
            PluginInfo(p.source, p.loaded, {k: tuple(v) for k, v in p.contributions.items()})
            for p in self._plugins.values()
        ]

    # -- building ----------------------------------------------------------------

    # Each build_* calls the factory with a copy of ``options`` and returns the object
    # guarded. Raises PluginError (naming the plugin) for an unknown name, a factory
    # that raises, or an object of the wrong shape; ConfigError passes through as is.

    def build_excitation_check(
        self, name: str, options: Mapping[str, Any] | None = None
    ) -> GuardedExcitationCheck:
        return self._build(GuardedExcitationCheck, ExcitationCheck, name, options)

    def build_detector(
        self, name: str, options: Mapping[str, Any] | None = None
    ) -> GuardedDetector:
        return self._build(GuardedDetector, Detector, name, options)

    def build_updater(self, name: str, options: Mapping[str, Any] | None = None) -> GuardedUpdater:
        return self._build(GuardedUpdater, Updater, name, options)

    def _lookup(self, kind: Kind, name: str) -> tuple[Spec, PluginSource]:
        table = self._specs[kind]
        if name in table:
            return table[name]
        available = ", ".join(sorted(table)) or "none"
        msg = f"no {kind.replace('_', ' ')} named {name!r}; available: {available}"
        broken = sorted({f.plugin for f in self._load_failures if f.stage != "build"})
        if broken:
            msg += f" (plugins that failed to load: {', '.join(broken)}; see `mpm plugins`)"
        raise PluginError(msg)

    def _build(
        self, guard: type[G], protocol: type, name: str, options: Mapping[str, Any] | None
    ) -> G:
        kind = guard.kind
        spec, source = self._lookup(kind, name)
        try:
            # A copy: the factory may consume its options without touching the config.
            obj: object = spec.factory(dict(options or {}))
        except ConfigError:
            raise  # the user's bad key, reported as such
        except Exception as err:
            text = _error_text(err)
            self._fail(source, "build", f"{kind} {name!r}: {text}")
            raise PluginError(
                f"{source.describe()} failed to build {kind} {name!r}: {text}"
            ) from err
        if not isinstance(obj, protocol):
            text = f"factory of {kind} {name!r} returned {type(obj).__name__}, not a {kind}"
            self._fail(source, "build", text)
            raise PluginError(f"{source.describe()}: {text}")
        return guard(name, obj, source, self._record_run)

    # -- recording ---------------------------------------------------------------

    def _fail(self, source: PluginSource, stage: Stage, error: str) -> None:
        failure = PluginFailure(source.plugin, stage, error, source.distribution)
        self._load_failures.append(failure)
        _log.warning("plugin %s: %s failed: %s", source.plugin, stage, error)

    def _record_run(self, kind: Kind, name: str, source: PluginSource, error: str) -> None:
        self._run_failures.append(PluginFailure(source.plugin, "run", error, source.distribution))
        self.run_failure_counts[f"{kind}:{name}"] += 1

    # -- loading (called by get_plugin_manager) ------------------------------------

    def _load_entrypoints(self) -> None:
        eps = importlib.metadata.entry_points(group=PROJECT)

        def order(ep: importlib.metadata.EntryPoint) -> tuple[int, str, str]:
            dist = (ep.dist.name or "").lower().replace("_", "-") if ep.dist else ""
            return (dist != HOST_DISTRIBUTION, dist, ep.name)

        for ep in sorted(eps, key=order):
            dist = ep.dist.name if ep.dist else None
            version = ep.dist.version if ep.dist else None
            source = PluginSource(ep.name, dist, version, ep.module)
            try:
                obj = ep.load()
            except Exception as err:
                self._add_record(_Plugin(source))
                self._fail(source, "import", f"cannot import {ep.value!r}: {_error_text(err)}")
                continue
            self._add(ep.name, obj, dist, version)

    def _add(self, name: str, obj: object, dist: str | None, version: str | None) -> None:
        module, path = _module_of(obj)
        record = _Plugin(PluginSource(name, dist, version, module, path), obj)
        if not self._add_record(record):
            return
        pm = self.plugin_manager
        try:
            pm.register(obj, name=name)
        except (pluggy.PluginValidationError, ValueError) as err:
            self._fail(record.source, "validate", str(err))
            return
        unknown = [
            caller.name
            for caller in pm.get_hookcallers(obj) or ()
            if not caller.has_spec()
            for impl in caller.get_hookimpls()
            if impl.plugin is obj and not impl.optionalhook
        ]
        if unknown:
            pm.unregister(obj)
            hooks = ", ".join(_suggest(h) for h in unknown)
            self._fail(record.source, "validate", f"unknown hook {hooks}")
            return
        record.loaded = True

    def _check_pending(self) -> None:
        """``pm.check_pending()`` as a safety net (:meth:`_add` checked each plugin already)."""
        for plugin in [p for p in self._plugins.values() if p.loaded]:
            try:
                self.plugin_manager.check_pending()
                return
            except pluggy.PluginValidationError as err:
                plugin = next((p for p in self._plugins.values() if p.obj is err.plugin), plugin)
                plugin.loaded = False
                self.plugin_manager.unregister(err.plugin)
                self._fail(plugin.source, "validate", str(err))

    def _add_record(self, record: _Plugin) -> bool:
        """Add a row for the plugin; ``False`` (and a failure) if its name is taken."""
        name = record.source.plugin
        if name not in self._plugins:
            self._plugins[name] = record
            return True
        self._plugins[f"{name} #{len(self._plugins)}"] = record  # still listed, never loaded
        first = self._plugins[name].source
        self._fail(record.source, "validate", f"plugin name {name!r} taken by {first.describe()}")
        return False

    def _collect(self) -> None:
        """Call every registration hookimpl on its own, in load order.

        Each hookimpl is called directly, with the arguments it asked for (what pluggy's
        own call loop does for a non-wrapper): one that raises loses only its own batch.
        """
        for kind, (hook_name, spec_type) in KINDS.items():
            impls = getattr(self.plugin_manager.hook, hook_name).get_hookimpls()
            for plugin in (p for p in self._plugins.values() if p.loaded):
                for impl in impls:
                    if impl.plugin is not plugin.obj or impl.wrapper or impl.hookwrapper:
                        continue
                    batch: list[Spec] = []
                    kwargs = {"register": _registrar(kind, spec_type, batch)}
                    try:
                        impl.function(*(kwargs[arg] for arg in impl.argnames))
                    except Exception as err:
                        self._fail(plugin.source, "register", f"{hook_name}: {_error_text(err)}")
                        continue
                    for spec in batch:
                        self._accept(kind, spec, plugin)

    def _accept(self, kind: Kind, spec: Spec, plugin: _Plugin) -> None:
        table = self._specs[kind]
        if spec.name in table:
            first = table[spec.name][1]
            self._fail(
                plugin.source,
                "register",
                f"duplicate {kind} {spec.name!r}: provided by {first.describe()} and by "
                f"{plugin.source.describe()}; keeping the first",
            )
            return
        table[spec.name] = (spec, plugin.source)
        plugin.contributions.setdefault(kind, []).append(spec.name)


def _registrar(kind: Kind, spec_type: type[Spec], batch: list[Spec]) -> Callable[[Spec], None]:
    """The ``register`` callback: checks each spec, collects it for the caller to commit."""

    def register(spec: Spec) -> None:
        if not isinstance(spec, spec_type):
            raise PluginError(
                f"register() for {kind}s takes a {spec_type.__name__}, got {type(spec).__name__}"
            )
        if not isinstance(spec.name, str) or not spec.name:
            raise PluginError(f"{kind} name must be a non-empty string, got {spec.name!r}")
        if not callable(spec.factory):
            raise PluginError(f"{kind} {spec.name!r}: factory is not callable")
        batch.append(spec)

    return register


def _suggest(hook: str) -> str:
    close = difflib.get_close_matches(hook, [h for h, _ in KINDS.values()], n=1)
    return f"{hook!r}" + (f" (did you mean {close[0]!r}?)" if close else "")


def get_plugin_manager(
    *, load_entrypoints: bool = True, plugins: Iterable[tuple[str, object]] = ()
) -> PluginHost:
    """A fresh :class:`PluginHost`: load, validate, collect. Never raises for a plugin's fault.

    Parameters
    ----------
    load_entrypoints : import every entry point of group ``mpm_monitor`` (built-ins
        included: they are declared there too). Tests pass ``False``.
    plugins : extra ``(name, plugin object)`` pairs registered after the entry points.
    """
    host = PluginHost()
    if load_entrypoints:
        host._load_entrypoints()
    for name, obj in plugins:
        host._add(name, obj, None, None)
    host._check_pending()
    host._collect()
    return host
