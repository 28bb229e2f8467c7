"""Seeded noise: one PCG64 generator per (seed, source), so sources are independent.

The stream of a source depends only on the run seed and the source's name (its CRC-32
is the spawn key), never on which other sources exist or how often they are used.
Samples are drawn in fixed blocks: the scalar plant and the batch plant consume the
very same numbers for the same seed.
"""

from __future__ import annotations

import zlib

import numpy as np

SOURCES = ("incl", "gyro", "gyro_rw", "road")
BLOCK = 1024


def generator(seed: int, source: str) -> np.random.Generator:
    if source not in SOURCES:
        raise ValueError(f"noise source={source!r} unknown; known: {SOURCES}")
    ss = np.random.SeedSequence(entropy=int(seed), spawn_key=(zlib.crc32(source.encode()),))
    return np.random.Generator(np.random.PCG64(ss))


class NoiseBlocks:
    """Standard-normal samples for N scenarios, refilled a block of ticks at a time.

    Scenarios whose ``used`` flag is False get zeros and cost no generator: their
    source's value is multiplied by a zero std anyway.
    """

    def __init__(self, seeds: list[int], source: str, used: list[bool]) -> None:
        self._gens = [generator(s, source) if u else None for s, u in zip(seeds, used, strict=True)]
        self._any = any(used)
        self._buf = np.zeros((BLOCK, len(seeds)))
        self._pos = BLOCK

    def next(self) -> np.ndarray:
        """The samples of this tick, one per scenario."""
        if self._pos == BLOCK:
            if self._any:
                # Fill scenario-major (contiguous rows), then transpose once: writing
                # each scenario's block down a column of the (BLOCK, N) buffer strides
                # N·8 bytes per sample, a cache miss each for large batches.
                rows = np.zeros((len(self._gens), BLOCK))
                for j, g in enumerate(self._gens):
                    if g is not None:
                        rows[j] = g.standard_normal(BLOCK)
                self._buf = np.ascontiguousarray(rows.T)
            self._pos = 0
        row = self._buf[self._pos]
        self._pos += 1
        return row


class NoiseStream:
    """The scalar plant's view of one source: plain floats, block-buffered."""

    def __init__(self, seed: int, source: str, used: bool = True) -> None:
        self._gen = generator(seed, source) if used else None
        self._buf: list[float] = [0.0] * BLOCK
        self._pos = BLOCK if used else 0

    def next(self) -> float:
        if self._pos == BLOCK:
            if self._gen is not None:
                self._buf = self._gen.standard_normal(BLOCK).tolist()
            self._pos = 0
        v = self._buf[self._pos]
        self._pos += 1
        return v
