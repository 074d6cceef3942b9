"""What the monitor believes of its controllers: signed model, history and event messages.

The one place the daemon decides whether a controller's message is trusted: it must be
an envelope signed by a key the monitor trusts for the controller role
(:mod:`monitor.wire.signing`), and name the plant whose key it came on. A forged or
replayed-elsewhere message raises :class:`~monitor.wire.signing.SignatureRejected`
(counted and reported by the caller; the store and the model in force are untouched).
"""

from __future__ import annotations

from monitor.wire.payload import (
    ControllerEvent,
    HistoryReply,
    ModelMessage,
    decode_event,
    decode_history,
    decode_model,
)
from monitor.wire.signing import SignatureRejected, Trust, unseal

__all__ = ["trusted_event", "trusted_history", "trusted_model"]


def _plant(kind: str, claimed: str, plant: str) -> None:
    if claimed != plant:
        raise SignatureRejected(f"a {kind} of plant {claimed!r} on plant {plant!r}'s key")


def trusted_model(raw: bytes, trust: Trust, plant: str) -> ModelMessage:
    """The controller's signed model announcement (or query reply) of ``plant``."""
    msg = decode_model(unseal("model", raw, trust).body)
    _plant("model", msg.plant, plant)
    return msg


def trusted_history(raw: bytes, trust: Trust, plant: str) -> HistoryReply:
    """The signed history reply of ``plant`` (its model versions included)."""
    msg = decode_history(unseal("history", raw, trust).body)
    _plant("history", msg.plant, plant)
    return msg


def trusted_event(raw: bytes, trust: Trust, plant: str) -> ControllerEvent:
    """The controller's signed event (an approval applied or refused) of ``plant``."""
    msg = decode_event(unseal("event", raw, trust).body)
    _plant("event", msg.plant, plant)
    return msg
