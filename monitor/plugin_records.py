"""What the plugin manager reports about plugins: where each came from, what it
registered, and what went wrong (the records :mod:`monitor.plugin_manager` keeps and
``mpm plugins`` prints), with the contribution kinds and their registration hooks.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from monitor.types import DetectorSpec, ExcitationCheckSpec, UpdaterSpec

__all__ = ["KINDS", "Kind", "PluginFailure", "PluginInfo", "PluginSource", "Spec", "Stage"]

Stage = Literal["import", "register", "validate", "build", "run"]
Kind = Literal["excitation_check", "detector", "updater"]
Spec = ExcitationCheckSpec | DetectorSpec | UpdaterSpec

KINDS: dict[Kind, tuple[str, type[Spec]]] = {
    "excitation_check": ("mpm_register_excitation_checks", ExcitationCheckSpec),
    "detector": ("mpm_register_detectors", DetectorSpec),
    "updater": ("mpm_register_updaters", UpdaterSpec),
}
"""Each contribution kind: its registration hook and the spec type it takes."""


@dataclass(frozen=True)
class PluginFailure:
    """One problem with one plugin, at one stage (the stages: :mod:`monitor.plugin_manager`)."""

    plugin: str
    stage: Stage
    error: str
    distribution: str | None = None

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class PluginSource:
    """Where a plugin comes from: distribution (``None`` when passed in directly) and module."""

    plugin: str
    distribution: str | None
    version: str | None
    module: str | None
    path: str | None = None

    def describe(self) -> str:
        dist = f"{self.distribution} {self.version}" if self.distribution else "direct"
        return f"plugin {self.plugin!r} ({dist}, module {self.module})"


@dataclass(frozen=True)
class PluginInfo:
    """One row of ``mpm plugins``: a plugin, whether it loaded, and what it registered."""

    source: PluginSource
    loaded: bool
    contributions: Mapping[Kind, Sequence[str]] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        s = self.source
        return {
            "name": s.plugin,
            "distribution": s.distribution,
            "version": s.version,
            "module": s.module,
            "path": s.path,
            "loaded": self.loaded,
            **{f"{kind}s": list(self.contributions.get(kind, ())) for kind in KINDS},
        }
