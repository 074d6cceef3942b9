"""Detector variants on the command line: ``NAME:key=value[:key=value...]``.

``mpm compare --detectors partial_correlation partial_correlation:partialling=oe`` runs
the same plugin twice on the same windows, once with the configuration's options and
once with ``partialling = "oe"`` on top, each scored under its own label. A value is
read as a TOML literal (``3``, ``0.4``, ``true``, ``"oe"``); anything that is not one
is taken as a bare string, so ``partialling=oe`` needs no quotes. The plugin checks
the options as it does those of ``mpm.toml``, so a misspelt key is named.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from monitor.errors import MpmError

if TYPE_CHECKING:
    from monitor.config import Config
    from monitor.plugin_manager import GuardedDetector, PluginHost

__all__ = ["DetectorVariant", "build_variant", "parse_variant"]


@dataclass(frozen=True)
class DetectorVariant:
    """A detector plugin ``name`` with option ``overrides``, scored as ``label``."""

    label: str
    name: str
    overrides: Mapping[str, Any] = field(default_factory=dict)


def _literal(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_variant(label: str) -> DetectorVariant:
    """``"partial_correlation:partialling=oe"`` -> name and option overrides."""
    name, *pairs = label.split(":")
    overrides: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not (sep and key.strip() and value.strip()):
            raise MpmError(f"--detectors: {label!r}: expected NAME or NAME:key=value[:key=value]")
        overrides[key.strip()] = _literal(value.strip())
    if not name.strip():
        raise MpmError(f"--detectors: {label!r}: no detector name")
    return DetectorVariant(label, name.strip(), overrides)


def build_variant(host: PluginHost, config: Config, label: str) -> GuardedDetector:
    """The guarded detector ``label`` names: the config's options, then the overrides."""
    variant = parse_variant(label)
    options = config.analysis.options_for("detectors", variant.name) | dict(variant.overrides)
    return host.build_detector(variant.name, options)
