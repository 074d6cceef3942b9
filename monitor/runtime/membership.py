"""Several monitors share the plants: membership by liveliness, assignment by rendezvous hashing.

Every monitor of a group declares the liveliness token ``<prefix>/@monitors/<group>/<member>``
and watches the group's tokens (with history, so a late member sees the others at once).
Each plant belongs to the live member with the highest score ``hash(member, plant)``
(rendezvous, or highest-random-weight, hashing): every member computes the same owner
from the same member set, without coordination or a leader. When a member leaves (its
process dies and the router drops its token), only its plants move, each to the member
with the next-highest score; a member that joins takes about ``1/n`` of the plants and
nothing else moves.

While a change propagates (the time the router takes to notice a dead link and tell the
others), two members can briefly disagree; at steady state each plant has exactly one
owner. The new owner of a plant rebuilds its window from the plant's history queryable.

Callbacks only update the member set under a lock and call ``on_change``; they never call
Zenoh.
"""

from __future__ import annotations

import contextlib
import hashlib
import threading
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import zenoh

__all__ = ["Membership", "assignment", "moved", "owner", "score"]


def score(member: str, plant: str) -> int:
    """Rendezvous weight of ``member`` for ``plant`` (64-bit BLAKE2b of both names)."""
    digest = hashlib.blake2b(f"{member}\x00{plant}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big")


def owner(plant: str, members: Iterable[str]) -> str | None:
    """The member that serves ``plant`` (``None`` without members); ties go to the name."""
    best: tuple[int, str] | None = None
    for m in members:
        cand = (score(m, plant), m)
        if best is None or cand > best:
            best = cand
    return None if best is None else best[1]


def assignment(plants: Iterable[str], members: Iterable[str]) -> dict[str, str | None]:
    """``{plant: owner}`` for every plant."""
    ms = sorted(set(members))
    return {p: owner(p, ms) for p in plants}


class Membership:
    """This monitor's place in a group of monitors sharing plants.

    Parameters
    ----------
    session
        An open Zenoh session (the caller closes it, after :meth:`close`).
    member
        This monitor's name: unique in the group, one key chunk (e.g. its certificate
        common name).
    prefix, group
        Tokens live under ``<prefix>/@monitors/<group>/``.
    on_change
        Called with the new member set after every change (from a Zenoh callback
        thread: it must not call Zenoh; hand the change to the main loop).
    """

    def __init__(
        self,
        session: zenoh.Session,
        member: str,
        *,
        prefix: str = "mpm",
        group: str = "default",
        on_change: Callable[[frozenset[str]], None] | None = None,
    ) -> None:
        for what, value in (("member", member), ("group", group)):
            if not value or any(c in value for c in "/*$?# "):
                raise ValueError(f"{what} {value!r} must be one plain key chunk")
        self.session = session
        self.member = member
        self.base = f"{prefix}/@monitors/{group}"
        self.on_change = on_change
        self._members: set[str] = {member}
        self._cond = threading.Condition()
        self._declared: list[Any] = []
        self._owned: dict[str, bool] = {}  # plant -> owned, for the current member set
        self.changes = 0

    def start(self, timeout: float = 2.0) -> Membership:
        """Declare this member's token, learn the live members, watch the group's tokens.

        The members already there are asked for once (bounded by ``timeout``) before this
        returns, so a monitor joining a running group does not first claim every plant.
        """
        live = self.session.liveliness()
        for reply in live.get(f"{self.base}/*", timeout=timeout):
            if reply.ok is not None:
                with self._cond:
                    self._members.add(str(reply.ok.key_expr).rsplit("/", 1)[-1])
                    self._owned.clear()
        self._declared = [
            live.declare_token(f"{self.base}/{self.member}"),
            live.declare_subscriber(f"{self.base}/*", self._on_token, history=True),
        ]
        return self

    def close(self) -> None:
        """Leave the group (the others take this member's plants over)."""
        for obj in self._declared:
            with contextlib.suppress(zenoh.ZError):
                obj.undeclare()
        self._declared.clear()

    def __enter__(self) -> Membership:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _on_token(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._cond:
            before = set(self._members)
            if sample.kind == zenoh.SampleKind.PUT:
                self._members.add(name)
            elif name != self.member:
                self._members.discard(name)
            if self._members == before:
                return
            self._owned.clear()
            self.changes += 1
            members = frozenset(self._members)
            self._cond.notify_all()
        if self.on_change is not None:
            self.on_change(members)

    @property
    def members(self) -> frozenset[str]:
        """The live members this one knows of (itself included)."""
        with self._cond:
            return frozenset(self._members)

    def owner(self, plant: str) -> str:
        """Who serves ``plant`` in the current member set."""
        result = owner(plant, self.members)
        assert result is not None  # this member is always in the set
        return result

    def owns(self, plant: str) -> bool:
        """Whether this member serves ``plant`` now (cached until the members change)."""
        with self._cond:
            cached = self._owned.get(plant)
            if cached is None:
                cached = self._owned[plant] = owner(plant, self._members) == self.member
            return cached

    def mine(self, plants: Iterable[str]) -> set[str]:
        """The plants of ``plants`` this member serves now."""
        members = self.members
        return {p for p in plants if owner(p, members) == self.member}

    def wait_for(self, pred: Callable[[frozenset[str]], bool], timeout: float) -> bool:
        """Wait (bounded) until ``pred(members)`` holds."""
        with self._cond:
            return self._cond.wait_for(lambda: pred(frozenset(self._members)), timeout)


def moved(before: Mapping[str, str | None], after: Mapping[str, str | None]) -> set[str]:
    """Plants whose owner differs between two assignments."""
    return {p for p in before if before[p] != after.get(p)}
