"""A scenario's measurement noise and disturbances, drawn chunk by chunk for as long as asked.

The live simulator draws them as it goes; a study draws a whole run at once. Either way
the samples depend on the seed only, never on how the run is cut into chunks.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from sim.model import CV_NAMES
from sim.scenario import Scenario

__all__ = ["ScenarioSignals"]


class ScenarioSignals:
    """Measurement noise and disturbances of a scenario, drawn chunk by chunk, forever.

    Each random source has its own generator spawned from ``seed`` (the noise, then
    each random walk), so the samples depend on the seed only, never on how the run is
    cut into chunks: ``next(10)`` then ``next(5)`` equals ``next(15)``.
    """

    def __init__(
        self,
        scenario: Scenario,
        seed: int,
        sample_time_h: float,
        noise_scale: float = 1.0,
    ) -> None:
        self.scenario = scenario
        self.sample_time_h = sample_time_h
        self.noise_scale = noise_scale
        children = np.random.SeedSequence(seed).spawn(1 + len(scenario.random_walks))
        self._noise_rng = np.random.default_rng(children[0])
        self._walk_rngs = [np.random.default_rng(c) for c in children[1:]]
        self._std = scenario.noise_std(noise_scale)
        self._levels = np.zeros(len(self._walk_rngs))
        self.n = 0

    def next(self, count: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Noise and disturbance, each (count, n_cv), for the next ``count`` samples."""
        n0 = self.n
        times = (n0 + np.arange(count)).astype(float) * self.sample_time_h
        prev = (n0 - 1) * self.sample_time_h if n0 > 0 else 0.0
        noise = self._noise_rng.normal(size=(count, len(CV_NAMES))) * self._std
        normals = [rng.normal(size=count) for rng in self._walk_rngs]
        disturbance, self._levels = self.scenario.disturbance_chunk(
            times, prev, self._levels, normals, self.noise_scale
        )
        self.n = n0 + count
        return noise, disturbance
