"""Random generators derived from (seed, purpose, indices): one independent stream per use."""

from __future__ import annotations

import zlib

import numpy as np


def derive_rng(seed: int, purpose: str, *indices: int) -> np.random.Generator:
    """The generator for `purpose` (e.g. "fleet", or "repositioning" with the tick index).

    The purpose enters as its CRC-32 (stable across processes, unlike `hash`), so every process
    that derives (seed, "repositioning", 7) gets the same stream.
    """
    key = (zlib.crc32(purpose.encode("utf-8")), *(int(i) for i in indices))
    return np.random.default_rng(np.random.SeedSequence(entropy=int(seed), spawn_key=key))
