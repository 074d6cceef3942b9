"""The out-of-tree test plugins of ``tests/plugins/`` and the fixtures that install them.

``good/`` holds the working ``mpm-flatline`` distribution and ``broken/`` holds
``mpm-broken``, each with a hand-made ``*.dist-info`` so that ``importlib.metadata``
finds their entry points exactly as it finds an installed wheel's.
"""

from __future__ import annotations

import importlib.metadata
from pathlib import Path

import pytest

PLUGIN_ROOTS = Path(__file__).parent / "plugins"
GOOD = PLUGIN_ROOTS / "good"
BROKEN = PLUGIN_ROOTS / "broken"


@pytest.fixture
def flatline_installed(monkeypatch: pytest.MonkeyPatch) -> None:
    """``mpm-flatline 0.1`` is importable and its dist-info visible to importlib.metadata."""
    monkeypatch.syspath_prepend(str(GOOD))


@pytest.fixture
def broken_installed(monkeypatch: pytest.MonkeyPatch, flatline_installed: None) -> None:
    """``mpm-broken 0.1`` (import, register and validate failures) next to mpm-flatline."""
    monkeypatch.syspath_prepend(str(BROKEN))


@pytest.fixture
def only_test_distributions(monkeypatch: pytest.MonkeyPatch) -> None:
    """Hide the built-in entry points, whose state depends on work in progress."""
    real = importlib.metadata.entry_points

    def entry_points(*, group: str) -> list[importlib.metadata.EntryPoint]:
        return [ep for ep in real(group=group) if ep.dist and ep.dist.name != "mpm-monitor"]

    monkeypatch.setattr(importlib.metadata, "entry_points", entry_points)
