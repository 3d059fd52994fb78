"""Seeded noise streams: one `numpy.random.Generator` per realisation, fed to kernels as arrays.

Realisation i of seed s uses PCG64(SeedSequence(s, spawn_key=(i,))) and only `random()`, so its
trajectory is the same in any batch, at any kernel chunk length (docs/model.md, "Noise").
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from tpacc_gym.core.step import NoiseBuffers


def realisation_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of realisation `index` of a run with `seed`."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(index,))))


def draws_bound(vehicles, n_steps: int):
    """Most uniforms one realisation can use in `n_steps` steps starting with `vehicles` vehicles.

    Two per vehicle per step and one per entering vehicle; at most one vehicle enters per lane
    per step, so step s has at most vehicles + 2s vehicles: sum = 2·n·(vehicles + n).
    Works elementwise on an array of vehicle counts.
    """
    return 2 * n_steps * (vehicles + n_steps)


class NoiseStreams:
    """Holds the generators of a batch and keeps their `NoiseBuffers` topped up."""

    def __init__(self, rngs: Sequence[np.random.Generator], width: int = 4096):
        self.rngs = list(rngs)
        batch = len(self.rngs)
        self.buffers = NoiseBuffers(
            values=np.zeros((batch, width)), cursor=np.zeros(batch, np.int64),
            filled=np.zeros(batch, np.int64),
        )

    def ensure(self, needed: np.ndarray) -> NoiseBuffers:
        """Make at least needed[b] unused numbers available to realisation b; returns buffers."""
        buf = self.buffers
        remaining = buf.filled - buf.cursor
        if (remaining >= needed).all():                    # the common case: nothing to do
            return buf
        # room for several calls' worth, so that step-by-step callers refill rarely
        width = max(buf.values.shape[1], min(8 * int(needed.max()), 1 << 16),
                    int(needed.max()))
        if width > buf.values.shape[1]:
            values = np.zeros((len(self.rngs), width))
            for b in range(len(self.rngs)):
                values[b, : remaining[b]] = buf.values[b, buf.cursor[b]: buf.filled[b]]
            buf = NoiseBuffers(values, np.zeros_like(buf.cursor), remaining.copy())
            self.buffers = buf
        for b in np.flatnonzero(remaining < needed):
            c, f = int(buf.cursor[b]), int(buf.filled[b])
            keep = f - c
            buf.values[b, :keep] = buf.values[b, c:f]
            self.rngs[b].random(out=buf.values[b, keep:])      # in place: the same numbers
            buf.cursor[b] = 0
            buf.filled[b] = width
        return buf

    def replace(self, b: int, rng: np.random.Generator) -> None:
        """Give realisation b a new generator and drop its unused numbers."""
        self.rngs[b] = rng
        self.buffers.cursor[b] = 0
        self.buffers.filled[b] = 0
