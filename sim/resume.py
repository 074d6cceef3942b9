"""Resuming ``mpm sim`` after a restart: what it must remember, and the replay.

The live loop is deterministic given the scenario, the seed, the extra set-points and
the approvals it applied (and at which sample), so a small JSON state file is enough:
a restarted simulator replays the run silently up to the last sample it recorded and
publishes on from there. Samples published after the last save and before a crash are
published again, with the same values (a consumer drops them as duplicates). Plant time
does not advance while the simulator is down.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec

from monitor.errors import ConfigError
from monitor.wire.payload import ApprovedModel, PayloadError, decode_approved, encode_approved
from sim.live import LiveLoop

__all__ = ["RunState", "load_state", "replay", "save_state"]

STATE_VERSION = 1


@dataclass
class RunState:
    """Who the run is (``identity``), how far it got and the approvals it applied."""

    identity: dict[str, Any]
    next_seq: int = 0
    run_id: str | None = None
    approvals: list[tuple[int, ApprovedModel]] = field(default_factory=list)


def run_identity(loop: LiveLoop, scenario_source: str) -> dict[str, Any]:
    """What must match for a state file to belong to this run."""
    return {
        "plant": loop.plant_id,
        "scenario": scenario_source,
        "seed": loop.seed,
        "setpoints": [[c.at_h, dict(c.values)] for c in loop.scenario.setpoints],
    }


def save_state(path: Path, state: RunState) -> None:
    """Write ``state`` atomically (a crash leaves the old file or the new one)."""
    doc = {
        "version": STATE_VERSION,
        "identity": state.identity,
        "next_seq": state.next_seq,
        "run_id": state.run_id,
        "approvals": [
            {"seq": seq, "approved": json.loads(encode_approved(a))} for seq, a in state.approvals
        ],
    }
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(doc))
    os.replace(tmp, path)


def load_state(path: Path, identity: dict[str, Any]) -> RunState | None:
    """The saved state of this run, ``None`` if there is no file yet.

    Raises
    ------
    ConfigError
        If the file is unreadable, malformed or belongs to another run.
    """
    if not path.exists():
        return None
    try:
        doc = json.loads(path.read_text())
        if doc.get("version") != STATE_VERSION:
            raise ValueError(f"version {doc.get('version')!r}, expected {STATE_VERSION}")
        approvals = [
            (int(item["seq"]), decode_approved(json.dumps(item["approved"]).encode()))
            for item in doc["approvals"]
        ]
        next_seq = int(doc["next_seq"])
        run_id = doc.get("run_id")
        if run_id is not None and not isinstance(run_id, str):
            raise ValueError(f"run_id {run_id!r} is not a string")
        saved = doc["identity"]
    except (OSError, ValueError, KeyError, TypeError, PayloadError, msgspec.MsgspecError) as err:
        raise ConfigError(f"{path}: not a usable mpm sim state file: {err}") from err
    # Compare as JSON would see them (tuples and lists alike).
    if json.loads(json.dumps(identity)) != saved:
        raise ConfigError(
            f"{path}: belongs to another run ({saved}); remove it or pass another --state-file"
        )
    if next_seq < 0 or any(s < 0 or s > next_seq for s, _ in approvals):
        raise ConfigError(f"{path}: next_seq and approval samples are inconsistent")
    return RunState(identity=saved, next_seq=next_seq, approvals=approvals, run_id=run_id)


def replay(loop: LiveLoop, state: RunState) -> None:
    """Step ``loop`` (fresh) silently to ``state.next_seq``, applying the approvals where
    they were applied; afterwards it is where the previous process left off (the same
    run, under the same ``run_id``)."""
    if state.run_id is not None:
        loop.run_id = state.run_id
    for seq, approved in sorted(state.approvals, key=lambda item: item[0]):
        while loop.n < seq:
            loop.step()
        reason = loop.check(approved)
        if reason is not None:
            raise ConfigError(
                f"state file: approval {approved.proposal_id} no longer fits: {reason}"
            )
        loop.apply(approved)
    while loop.n < state.next_seq:
        loop.step()
