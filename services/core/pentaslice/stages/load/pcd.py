"""PCL's PCD point clouds: ASCII, binary and binary_compressed (LZF) bodies.

The header lists FIELDS with their SIZE, TYPE (F float, I signed, U unsigned) and COUNT; x, y, z
are read and normal_x, normal_y, normal_z when present; every other field (rgb, curvature,
descriptors, padding) is skipped. A binary body holds one packed record per point; a compressed
body holds every field's values for all points one field after another, LZF-compressed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pentaslice.geometry.types import FloatArray
from pentaslice.stages.load.text_tables import content_lines, numeric_table
from pentaslice_contracts.errors import InputError

_HEADER_LIMIT = 1 << 16
_TYPES = {("F", 4), ("F", 8), ("I", 1), ("I", 2), ("I", 4), ("I", 8), ("U", 1), ("U", 2), ("U", 4), ("U", 8)}
_KIND = {"F": "f", "I": "i", "U": "u"}
_WANTED = (("x",), ("y",), ("z",), ("normal_x", "nx"), ("normal_y", "ny"), ("normal_z", "nz"))


@dataclass(frozen=True)
class _PcdHeader:
    fields: tuple[str, ...]
    types: tuple[str, ...]  # numpy codes such as '<f4'
    counts: tuple[int, ...]
    points: int
    data: str  # ascii, binary or binary_compressed
    start: int  # byte offset of the body
    lines: int  # lines before the body


def read_pcd(name: str, data: bytes) -> tuple[FloatArray, FloatArray | None, list[str]]:
    """(points (n, 3) float64, normals (n, 3) float64 or None, notes) of a PCD file; InputError when malformed."""
    header = _header(name, data)
    indices = [next((header.fields.index(f) for f in options if f in header.fields), -1) for options in _WANTED]
    for axis, index in zip("xyz", indices[:3], strict=True):
        if index < 0:
            raise InputError(f"{name} is malformed: its PCD FIELDS ({' '.join(header.fields)}) have no {axis!r}")
    wanted = [index for index in indices if index >= 0] if min(indices[3:]) >= 0 else indices[:3]
    for index in wanted:
        if header.counts[index] != 1:
            raise InputError(
                f"{name} is malformed: PCD field {header.fields[index]!r} has COUNT {header.counts[index]}"
            )
    if header.data == "ascii":
        table = _ascii_columns(name, data, header, wanted)
    elif header.data == "binary":
        table = _binary_columns(name, data, header, wanted)
    else:
        table = _compressed_columns(name, data, header, wanted)
    return table[:, :3], table[:, 3:6] if len(wanted) == 6 else None, []


def _header(name: str, data: bytes) -> _PcdHeader:
    entries: dict[str, list[str]] = {}
    position, lines = 0, 0
    while "DATA" not in entries:
        end = data.find(b"\n", position, _HEADER_LIMIT)
        if end < 0:
            raise InputError(f"{name} is malformed: its PCD header has no 'DATA ascii|binary|binary_compressed' line")
        words = data[position:end].decode("ascii", errors="replace").split()
        position, lines = end + 1, lines + 1
        if words and not words[0].startswith("#"):
            entries[words[0].upper()] = words[1:]
    fields = tuple(entries.get("FIELDS", ()))
    sizes, kinds = entries.get("SIZE", []), [kind.upper() for kind in entries.get("TYPE", [])]
    counts = entries.get("COUNT", ["1"] * len(fields))
    if not fields or not len(fields) == len(sizes) == len(kinds) == len(counts):
        raise InputError(
            f"{name} is malformed: its PCD header names {len(fields)} FIELDS but gives {len(sizes)} SIZE,"
            f" {len(kinds)} TYPE and {len(counts)} COUNT values"
        )
    if not all(size.isdigit() for size in sizes) or not all(count.isdigit() for count in counts):
        raise InputError(f"{name} is malformed: its PCD SIZE and COUNT values must be whole numbers")
    bad = [f"{field} {kind}{size}" for field, kind, size in zip(fields, kinds, sizes, strict=True)]
    bad = [text for text, kind, size in zip(bad, kinds, sizes, strict=True) if (kind, int(size)) not in _TYPES]
    if bad:
        raise InputError(f"{name} is malformed: PCD fields with an unknown TYPE/SIZE: {', '.join(bad)}")
    mode = entries["DATA"][0].lower() if entries["DATA"] else ""
    if mode not in ("ascii", "binary", "binary_compressed"):
        raise InputError(f"{name} is malformed: PCD 'DATA {mode}' is none of ascii, binary, binary_compressed")
    return _PcdHeader(
        fields,
        tuple(f"<{_KIND[kind]}{size}" for kind, size in zip(kinds, sizes, strict=True)),
        tuple(int(count) for count in counts),
        _point_count(name, entries),
        mode,
        position,
        lines,
    )


def _point_count(name: str, entries: dict[str, list[str]]) -> int:
    if entries.get("POINTS", [""])[0].isdigit():
        return int(entries["POINTS"][0])
    width, height = entries.get("WIDTH", [""])[0], entries.get("HEIGHT", ["1"])[0]
    if width.isdigit() and height.isdigit():
        return int(width) * int(height)
    raise InputError(f"{name} is malformed: its PCD header gives neither POINTS nor WIDTH and HEIGHT")


def _ascii_columns(name: str, data: bytes, header: _PcdHeader, wanted: list[int]) -> FloatArray:
    text = content_lines(data[header.start :], first_number=header.lines + 1)
    if len(text) < header.points:
        raise InputError(f"{name} is truncated: its PCD header declares {header.points:,} points, found {len(text):,}")
    table = numeric_table(name, text.select(slice(0, header.points)), sum(header.counts))
    first_column = np.cumsum((0, *header.counts))
    return table[:, first_column[wanted]]


def _record(header: _PcdHeader) -> np.dtype[np.void]:
    return np.dtype(
        [
            (f"f{index}", code, (count,)) if count > 1 else (f"f{index}", code)
            for index, (code, count) in enumerate(zip(header.types, header.counts, strict=True))
        ]
    )


def _binary_columns(name: str, data: bytes, header: _PcdHeader, wanted: list[int]) -> FloatArray:
    record = _record(header)
    needed = header.start + header.points * record.itemsize
    if needed > len(data):
        held = max(0, len(data) - header.start) // record.itemsize
        raise InputError(
            f"{name} is truncated: {header.points:,} PCD points of {record.itemsize} bytes need bytes"
            f" {header.start:,} to {needed:,}, but the file ends at byte {len(data):,} ({held:,} complete points)"
        )
    rows = np.frombuffer(data, dtype=record, count=header.points, offset=header.start)
    return np.stack([rows[f"f{index}"].astype(np.float64) for index in wanted], axis=1)


def _compressed_columns(name: str, data: bytes, header: _PcdHeader, wanted: list[int]) -> FloatArray:
    if len(data) < header.start + 8:
        raise InputError(f"{name} is truncated: its binary_compressed PCD body has no size words")
    compressed, expanded = (int(v) for v in np.frombuffer(data, dtype="<u4", count=2, offset=header.start))
    if header.start + 8 + compressed > len(data):
        raise InputError(
            f"{name} is truncated: its compressed PCD body needs bytes {header.start + 8:,} to"
            f" {header.start + 8 + compressed:,}, but the file ends at byte {len(data):,}"
        )
    record = _record(header)
    if expanded != header.points * record.itemsize:
        raise InputError(
            f"{name} is malformed: its compressed PCD body expands to {expanded:,} bytes, but {header.points:,}"
            f" points of {record.itemsize} bytes need {header.points * record.itemsize:,}"
        )
    raw = lzf_decompress(name, data[header.start + 8 : header.start + 8 + compressed], expanded)
    sizes = [np.dtype(code).itemsize * count for code, count in zip(header.types, header.counts, strict=True)]
    block_start = np.cumsum([0, *sizes]) * header.points
    return np.stack(
        [
            np.frombuffer(raw, dtype=header.types[index], count=header.points, offset=int(block_start[index]))
            for index in wanted
        ],
        axis=1,
    ).astype(np.float64)


def lzf_decompress(name: str, data: bytes, expanded: int) -> bytes:
    """LZF (liblzf, as PCL writes it) decompression of ``data`` into ``expanded`` bytes.

    A control byte below 32 starts a run of that many + 1 literal bytes; otherwise its top 3 bits
    are a copy length - 2 (7 means one more length byte follows) and its low 5 bits with the next
    byte a distance - 1 back into the output. Copies may overlap their own output.
    """
    out = bytearray()
    position = 0
    try:
        while position < len(data):
            control = data[position]
            position += 1
            if control < 32:
                if position + control + 1 > len(data):
                    raise IndexError
                out += data[position : position + control + 1]
                position += control + 1
                continue
            length = control >> 5
            if length == 7:
                length += data[position]
                position += 1
            distance = ((control & 31) << 8) + data[position] + 1
            position += 1
            length += 2
            if distance > len(out):
                raise IndexError
            start = len(out) - distance
            if distance >= length:
                out += out[start : start + length]
            else:
                out += (out[start:] * (length // distance + 1))[:length]
    except IndexError:
        raise InputError(
            f"{name} is malformed: its LZF-compressed PCD body is corrupt near byte {position:,} of the block"
        ) from None
    if len(out) != expanded:
        raise InputError(
            f"{name} is malformed: its compressed PCD body expands to {len(out):,} bytes, not {expanded:,}"
        )
    return bytes(out)
