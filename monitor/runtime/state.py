"""The controller model's element state, tracked from the MV stream.

A window's residual is right only if the model's state at the window's first sample
is right. The daemon keeps an *anchor*: the state of the model in force at one
sealed sample (``seq``), carried forward over sealed MV rows with
:func:`propagate` (chunked propagation equals one-shot simulation, to rounding). The
anchor is *trusted* from ``trusted_from`` on:

* exact (``trusted_from = seq``) when it started at the plant's first sample, seq 0,
  where the plant is at rest at the operating point, and no MV was ever missing;
* otherwise it starts from a guess (rest) at the first sample it saw after the
  unknown stretch and is trusted after ``warmup`` samples of propagation, when the
  transients of the stable elements have died out (the near-integrators keep a
  nearly constant offset, which the detectors' residual models absorb). The warm-up
  is what the model needs (:func:`warmup_needed_h`: its slowest stable element decayed
  to 3%, plus its longest delay), at most the configured ``warmup_h``.

A model switch (controller redesign) keeps the anchor's sample: elements the new
model did not change keep their state, an element whose gain alone changed has its
state scaled by the gain ratio (exact: the response is linear in ``k``), and any other
changed element restarts from the guess, with a new warm-up.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sim.lti import ElementState, history_length, simulate_elements
from sim.model import ModelMatrix

__all__ = ["Anchor", "propagate", "switch_model", "warmup_needed_h"]

FloatArray = NDArray[np.float64]
SETTLED = 0.03  # the fraction of a transient left when the state is trusted
STABLE_A = 1e-4  # 1/h: slower poles act as integrators over any window


def warmup_needed_h(model: ModelMatrix) -> float:
    """Hours for the slowest stable element's transient to fall to ``SETTLED``, plus
    the longest delay (0 when every element integrates).

    Parameters
    ----------
    model : the model whose state is propagated (poles ``a`` in 1/h, delays in h).
    """
    elements = [e for row in model.elements for e in row]
    poles = [e.a for e in elements if e.a > STABLE_A and e.k != 0.0]
    if not poles:
        return 0.0
    return float(np.log(1.0 / SETTLED) / min(poles) + max(e.th for e in elements))


def propagate(model: ModelMatrix, state: ElementState, du: FloatArray) -> ElementState:
    """The element state after applying the MV deviations ``du`` (N, n_mv) from ``state``."""
    n = du.shape[0]
    if n == 0:
        return state
    n_hist = max(history_length(model), state.past_inputs.shape[1])
    ext = simulate_elements(model, np.vstack([du, du[-1:]]), _fit(state, n_hist))
    past = np.concatenate([du[::-1].T, _fit(state, n_hist).past_inputs], axis=1)
    return ElementState(ext[n].copy(), past[:, :n_hist].copy())


def _fit(state: ElementState, n_hist: int) -> ElementState:
    past = state.past_inputs
    if past.shape[1] >= n_hist:
        return state
    pad = np.zeros((past.shape[0], n_hist - past.shape[1]))
    return ElementState(state.outputs, np.concatenate([past, pad], axis=1))


@dataclass(frozen=True)
class Anchor:
    """The model state at sealed sample ``seq``; trusted for windows from ``trusted_from``."""

    seq: int
    state: ElementState
    trusted_from: int

    @classmethod
    def guess(cls, model: ModelMatrix, seq: int, warmup: int) -> Anchor:
        """Rest at ``seq``: exact if ``seq == 0`` (the plant's first sample)."""
        return cls(seq, ElementState.zeros(model), seq if seq == 0 else seq + warmup)

    def advance(self, model: ModelMatrix, du: FloatArray) -> Anchor:
        return Anchor(self.seq + du.shape[0], propagate(model, self.state, du), self.trusted_from)


def switch_model(anchor: Anchor, old: ModelMatrix, new: ModelMatrix, warmup: int) -> Anchor:
    """The new model's state at the anchor's sample (module docstring)."""
    outputs = anchor.state.outputs.copy()
    unknown = False
    for i, (row_old, row_new) in enumerate(zip(old.elements, new.elements, strict=True)):
        for j, (eo, en) in enumerate(zip(row_old, row_new, strict=True)):
            if eo == en:
                continue
            if eo.a == en.a and eo.th == en.th and eo.k != 0.0:
                outputs[i, j] *= en.k / eo.k
            else:
                outputs[i, j] = 0.0
                unknown = True
    n_hist = max(history_length(new), anchor.state.past_inputs.shape[1])
    unknown = unknown or n_hist > anchor.state.past_inputs.shape[1]
    state = _fit(ElementState(outputs, anchor.state.past_inputs), n_hist)
    trusted = anchor.trusted_from
    if unknown and anchor.seq != 0:
        trusted = max(trusted, anchor.seq + warmup)
    return Anchor(anchor.seq, state, trusted)
