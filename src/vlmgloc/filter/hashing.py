"""An open-addressing hash table of non-negative int64 keys, for compiled kernels that group or count
particles by a packed bin key without sorting (numba's sorts are slow; numpy's need a call of their own)."""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

EMPTY = -1
"""The value of an empty slot (packed bin keys are never negative)."""


@numba.njit(cache=True, nogil=True)
def table_bits(n: int) -> int:  # pragma: no cover - compiled
    """log2 of the table size for ``n`` keys: at least twice as many slots as keys."""
    bits = 1
    while (1 << bits) < 2 * n:
        bits += 1
    return bits


@numba.njit(cache=True, nogil=True)
def key_slot(slot_key: NDArray[np.int64], key: int | np.int64, bits: int) -> int:  # pragma: no cover - compiled
    """The slot holding ``key`` in a table of ``2**bits`` slots, or the empty slot where it belongs
    (Fibonacci hashing, linear probing)."""
    mask = (1 << bits) - 1
    slot = np.int64((np.uint64(key) * np.uint64(0x9E3779B97F4A7C15)) >> np.uint64(64 - bits))
    while slot_key[slot] != EMPTY and slot_key[slot] != key:
        slot = (slot + 1) & mask
    return int(slot)
