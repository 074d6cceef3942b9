"""Rival explanations of a chosen element, and the one rule that makes it ambiguous.

A rival generator takes a chosen element, the chosen hypothesis set and the row's
design, and proposes :class:`Rival` explanations: hypotheses without the element
(``hypotheses``), and the chosen set given the same extra disturbances
(``baseline``). An element is *ambiguous* when any rival's best score comes within
:data:`SWAP_MARGIN` of the better of the chosen model's score and its baseline: the
window cannot tell the element's error from the rival. Generators are registered in
:data:`RIVALS` (in order) by :func:`register_rival`; each is switched by an option
of the detector (a missing option means on).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from itertools import combinations

from plugins.row_design import BlockKey, Hypothesis, RowDesign, Variant

__all__ = ["RIVALS", "SWAP_MARGIN", "Chosen", "Rival", "RivalGenerator", "register_rival"]

SWAP_MARGIN = 3.0
"""Log-likelihood (BIC) lead a chosen element needs over a rival: odds of 20 to 1,
"strong" evidence on Kass and Raftery's (1995) scale."""

STEP_SHAPES = (("step",), ("step", "step"), ("ramp", "step"), ("step", "ramp"))
"""The disturbances a step rival adds, in the order their onsets are fitted: a step,
two steps (a feed change and its correction), a step with a late drift."""


@dataclass(frozen=True)
class Chosen:
    """The row's chosen model: its blocks, variant and score, and the row's blocks."""

    blocks: frozenset[BlockKey]
    variant: Variant
    score: float
    order: tuple[str, ...]  # the row's model elements, in row order
    delayed: tuple[str, ...]  # elements with a rival-only delayed block
    unexcited: tuple[str, ...]  # elements whose MV moved too little


@dataclass(frozen=True)
class Rival:
    """A rival explanation of one chosen element, as the review shows it."""

    label: str
    hypotheses: tuple[Hypothesis, ...]
    baseline: tuple[Hypothesis, ...] = ()


RivalGenerator = Callable[[str, Chosen, RowDesign], Iterator[Rival]]

RIVALS: list[tuple[str, RivalGenerator]] = []
"""``(option, generator)`` in the order their labels appear in a reason."""


def register_rival(option: str) -> Callable[[RivalGenerator], RivalGenerator]:
    """Register a rival generator, switched by the detector option ``option``."""

    def add(generator: RivalGenerator) -> RivalGenerator:
        RIVALS.append((option, generator))
        return generator

    return add


def under_every_variant(
    design: RowDesign, blocks: set[BlockKey], dist: tuple[str, ...] = ()
) -> tuple[Hypothesis, ...]:
    """``blocks`` (with the disturbances ``dist``) under each deterministic part and
    noise model of the row."""
    return tuple(Hypothesis.of(blocks, v, dist) for v in design.variants)


def model(names: set[str] | frozenset[str] | tuple[str, ...]) -> set[BlockKey]:
    return {(n, "model") for n in names}


@register_rival("swap_rivals")
def swap_rivals(x: str, chosen: Chosen, design: RowDesign) -> Iterator[Rival]:
    """Another element of the row, or two together, in ``x``'s place."""
    names = {e for e, _ in chosen.blocks}
    for size in range(1, len(chosen.order)):
        for other in combinations(chosen.order, size):
            new = set(other) - names
            if x in other or not new:
                continue  # x kept, or x merely dropped (its own test's business)
            label = " and ".join(n for n in chosen.order if n in new)
            yield Rival(label, under_every_variant(design, model(other)))


@register_rival("drift_rivals")
def drift_rivals(x: str, chosen: Chosen, design: RowDesign) -> Iterator[Rival]:
    """The row without ``x`` under a drifting disturbance: a line or a ramp from the
    maximum-likelihood onset (among the variants the chosen set was scored with), or
    a ramp whose onset is fitted with the remaining elements."""
    if "line" not in design.nuisances:
        return
    rest = model({e for e, _ in chosen.blocks} - {x})
    drifting = [h for h in under_every_variant(design, rest) if h.variant.nuisance != "level"]
    refitted = [
        Hypothesis.of(rest, Variant("level", k), ("ramp",)) for k in range(len(design.noise))
    ]
    yield Rival("a drift instead", (*drifting, *refitted))


@register_rival("step_rivals")
def step_rivals(x: str, chosen: Chosen, design: RowDesign) -> Iterator[Rival]:
    """The row without ``x`` with one step, two, or a step and a late drift, each onset
    fitted; the chosen set is given the same (a step really in the window, away from
    the change, must not count for the rival alone)."""
    names = {e for e, _ in chosen.blocks}
    rest, kept = model(names - {x}), model(names)
    rivals = [h for s in STEP_SHAPES for h in under_every_variant(design, rest, s)]
    baseline = [h for s in STEP_SHAPES for h in under_every_variant(design, kept, s)]
    yield Rival("a step disturbance instead", tuple(rivals), tuple(baseline))


@register_rival("unexcited_rivals")
def unexcited_rivals(x: str, chosen: Chosen, design: RowDesign) -> Iterator[Rival]:
    """An element whose MV moved too little for a verdict of its own, in ``x``'s place."""
    rest = model({e for e, _ in chosen.blocks} - {x})
    for y in chosen.unexcited:
        blocks = rest | {(y, "unexcited")}
        yield Rival(f"{y} (too weakly excited to judge)", under_every_variant(design, blocks))


@register_rival("delay_rivals")
def delay_rivals(x: str, chosen: Chosen, design: RowDesign) -> Iterator[Rival]:
    """An element the model has without a delay, given one, in ``x``'s place."""
    names = {e for e, _ in chosen.blocks}
    for y in chosen.delayed:
        if y == x:
            continue
        blocks = model(names - {x, y}) | {(y, "delayed")}
        yield Rival(f"{y} (with a delay)", under_every_variant(design, blocks))


def ambiguities(
    chosen: Chosen, design: RowDesign, options: Mapping[str, float]
) -> tuple[dict[str, list[str]], list[dict[str, object]]]:
    """Every rival of every chosen element, scored, and the labels that make each
    ambiguous (the one rule: a rival within :data:`SWAP_MARGIN`).

    Returns the ambiguous elements' labels and the scored rivals (element, label,
    rival score, chosen score, ambiguous) for the review.
    """
    labels: dict[str, list[str]] = {}
    table: list[dict[str, object]] = []
    for x in [n for n in chosen.order if (n, "model") in chosen.blocks]:
        for option, generator in RIVALS:
            if not options.get(option, 1):
                continue
            for rival in generator(x, chosen, design):
                score = float(design.best(list(rival.hypotheses)))
                against = float(max([chosen.score, *(design.score(h) for h in rival.baseline)]))
                close = bool(against - score < SWAP_MARGIN)
                table.append(
                    {"element": x, "rival": rival.label, "score": score, "chosen": against}
                    | {"ambiguous": close}
                )
                if close and rival.label not in labels.get(x, []):
                    labels.setdefault(x, []).append(rival.label)
    return labels, table
