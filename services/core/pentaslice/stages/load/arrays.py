"""Array helpers for the repair steps: fast sorting and grouping of identical rows, chunked loops.

numpy's ``np.sort`` of int64 is several times faster than ``np.argsort`` (SIMD), so where a key
and a row index fit into 63 bits together they are packed into one int64 and sorted once; the
index then falls out of the low bits, and equal keys stay in index order.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from pentaslice.geometry.types import IntArray

_MIX = np.uint64(0x9E3779B97F4A7C15)
_FINAL = np.uint64(0xBF58476D1CE4E5B9)


def chunks(count: int, size: int = 1 << 17) -> list[slice]:
    """Slices covering range(count): per-face temporaries stay small on 800k-face meshes."""
    return [slice(start, min(start + size, count)) for start in range(0, count, size)]


def sort_keys(keys: IntArray, key_bound: int) -> tuple[IntArray, IntArray]:
    """(order, sorted keys) for (k,) int64 keys in [0, key_bound); equal keys in index order.

    Consumes ``keys``: it is sorted in place when key and index fit one int64.
    """
    index_bits = max(1, (len(keys) - 1).bit_length())
    if (key_bound - 1).bit_length() + index_bits > 63:
        order = np.argsort(keys, kind="stable")
        return order, keys[order]
    packed = keys
    packed <<= index_bits
    packed |= np.arange(len(keys), dtype=np.int64)
    packed.sort()
    order = packed & ((1 << index_bits) - 1)
    packed >>= index_bits
    return order, packed


def group_rows(rows: NDArray[np.generic], hash_bits: int | None = None) -> tuple[IntArray, IntArray]:
    """Group bitwise-identical rows of a (k, c) array of 4- or 8-byte items.

    Returns first: (u,) int64 index of each group's first row, ascending (groups are numbered in
    order of first appearance, which keeps the file's locality), and inverse: (k,) int64 group of
    every row. hash_bits defaults to all the bits the row index leaves free; tests pass a few bits
    to force hash collisions.
    """
    count = len(rows)
    if count == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    bits: NDArray[np.unsignedinteger[Any]] = np.ascontiguousarray(rows).view(
        np.uint32 if rows.dtype.itemsize == 4 else np.uint64
    )
    # Rows are grouped by a hash short enough to share an int64 with the row index; rows whose
    # hash collides with a different row's are found below and grouped exactly.
    hash_bits = hash_bits or 63 - max(1, (count - 1).bit_length())
    hashes = bits[:, 0].astype(np.uint64)
    for column in range(1, bits.shape[1]):
        hashes *= _MIX
        np.bitwise_xor(hashes, bits[:, column], out=hashes)
    hashes ^= hashes >> np.uint64(31)
    hashes *= _FINAL
    hashes >>= np.uint64(64 - hash_bits)
    order, sorted_hashes = sort_keys(hashes.view(np.int64), 1 << hash_bits)
    del hashes
    starts = np.empty(count, dtype=bool)
    starts[0] = True
    np.not_equal(sorted_hashes[1:], sorted_hashes[:-1], out=starts[1:])
    first = order[starts]
    # The sorted hashes are done with: their buffer takes the group numbers in sorted order.
    group_in_order = np.cumsum(starts, out=sorted_hashes)
    del starts, sorted_hashes
    group_in_order -= 1
    inverse = np.empty(count, np.int64)
    inverse[order] = group_in_order
    del order, group_in_order
    differs = np.zeros(count, dtype=bool)
    for chunk in chunks(count):
        representative = first[inverse[chunk]]
        for column in range(bits.shape[1]):
            differs[chunk] |= bits[chunk, column] != bits[representative, column]
    if differs.any():
        colliding = np.flatnonzero(differs)
        _, colliding_first, colliding_group = np.unique(bits[colliding], axis=0, return_index=True, return_inverse=True)
        inverse[colliding] = len(first) + colliding_group.reshape(-1)
        first = np.concatenate([first, colliding[colliding_first]])
    return number_by_first(first, inverse)


def number_by_first(first: IntArray, inverse: IntArray) -> tuple[IntArray, IntArray]:
    """Renumber groups so that group i is the one whose first member comes i-th.

    first: (u,) distinct int64 row indices; inverse: (k,) int64 group of every row. Returns both
    renumbered, first ascending; ``inverse`` is consumed (renumbered in place).
    """
    taken = np.zeros(int(first.max()) + 1 if len(first) else 0, dtype=bool)
    taken[first] = True
    rank = np.cumsum(taken)
    rank -= 1
    renumber = rank[first]
    del rank
    for chunk in chunks(len(inverse)):
        inverse[chunk] = renumber[inverse[chunk]]
    return np.flatnonzero(taken), inverse
