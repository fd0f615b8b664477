"""Input file-format sniffing from a file name and its first bytes (standard library only).

The API sniffs uploads before storing them and the core sniffs again before parsing, so the rules
live here once. Content wins over the extension; the extension only decides what content cannot
(binary STL has no magic number).
"""

from __future__ import annotations

import math
import re
import struct

from pentaslice_contracts.errors import InputError

MESH_FORMATS = ("stl", "obj", "ply", "3mf")
POINT_CLOUD_FORMATS = ("ply", "xyz", "pcd")
SNIFF_BYTES = 4096
"""How many leading bytes ``sniff_format`` needs to decide; more are ignored."""

_SUPPORTED = "is not a supported mesh (STL, OBJ, PLY, 3MF)"
_OBJ_KEYWORDS = frozenset(
    b"v vt vn vp f l p o g s mtllib usemtl cstype deg bmat step curv curv2 surf parm trim hole"
    b" scrv sp end con mg lod shadow_obj trace_obj ctech stech call csh".split()
)
_NUMBER = re.compile(rb"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?|[-+]?(nan|inf|infinity)", re.IGNORECASE)
_FOREIGN_MAGIC = (
    (b"\x89PNG", "it is a PNG image"),
    (b"\xff\xd8\xff", "it is a JPEG image"),
    (b"GIF8", "it is a GIF image"),
    (b"%PDF", "it is a PDF document"),
    (b"\x1f\x8b", "it is gzip-compressed: unpack it first"),
    (b"7z\xbc\xaf", "it is a 7-Zip archive: unpack it first"),
    (b"Rar!", "it is a RAR archive: unpack it first"),
    (b"ISO-10303-21", "it is a STEP CAD file: export it as STL or 3MF"),
    (b"OFF\n", "it is an OFF mesh: convert it to STL, OBJ, PLY or 3MF"),
    (b"OFF\r\n", "it is an OFF mesh: convert it to STL, OBJ, PLY or 3MF"),
)


def sniff_format(name: str, head: bytes) -> str:
    """Return 'stl', 'obj', 'ply', '3mf', 'xyz' or 'pcd' for a file named ``name`` starting with ``head``.

    Only the first ``SNIFF_BYTES`` of ``head`` are looked at. Raises InputError naming the file
    when it is empty or none of the supported formats.
    """
    head = head[:SNIFF_BYTES]
    extension = name.rsplit(".", 1)[-1].lower() if "." in name else ""
    if not head:
        raise InputError(f"{name} {_SUPPORTED}: the file is empty")
    if re.match(rb"ply\r?\n", head):
        return "ply"
    if head.startswith(b"PK\x03\x04"):
        return _sniff_zip(name, head, extension)
    if _is_pcd(head):
        return "pcd"
    foreign = next((description for magic, description in _FOREIGN_MAGIC if head.startswith(magic)), None)
    if foreign is not None:
        raise InputError(f"{name} {_SUPPORTED}: {foreign}")
    text = _as_text(head)
    if text is not None:
        found = _sniff_text(text, extension)
        if found is not None:
            return found
    elif extension == "stl" or _looks_like_binary_stl(head):
        # Binary STL has no magic number; whether it is intact is checked when it is parsed.
        return "stl"
    raise InputError(f"{name} {_SUPPORTED}: {_describe_unknown(text, extension)}")


def _sniff_zip(name: str, head: bytes, extension: str) -> str:
    # 3MF is an OPC zip; its model part is usually the first or third entry, so its local header
    # name shows within the first few KB.
    if extension == "3mf" or b"3D/3dmodel.model" in head or b"3d/3dmodel.model" in head.lower():
        return "3mf"
    raise InputError(f"{name} {_SUPPORTED}: it is a zip archive without a 3D/3dmodel.model part, so not a 3MF")


def _is_pcd(head: bytes) -> bool:
    header = head.split(b"\nDATA", 1)[0]
    lines = [line.strip() for line in header.splitlines() if line.strip() and not line.startswith(b"#")]
    return bool(lines) and lines[0].startswith(b"VERSION") and any(line.startswith(b"FIELDS") for line in lines)


def _as_text(head: bytes) -> str | None:
    """The head decoded as text, or None when it holds bytes that text files do not."""
    if b"\x00" in head:
        return None
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError as exc:
        # A multi-byte character cut at the end of the head is still text.
        if exc.start < len(head) - 3:
            return None
        text = head[: exc.start].decode("utf-8")
    controls = sum(1 for char in text if ord(char) < 32 and char not in "\t\r\n\f\v")
    return None if controls else text


def _sniff_text(text: str, extension: str) -> str | None:
    stripped = text.lstrip().lower()
    if stripped.startswith("solid") and ("facet" in stripped or "endsolid" in stripped):
        return "stl"
    lines = text.encode().splitlines()
    if not text.endswith(("\n", "\r")) and len(lines) > 1:
        lines = lines[:-1]  # the head may cut the last line short
    content = [line.split() for line in lines if line.strip() and not line.lstrip().startswith(b"#")]
    if not content:
        return None
    if all(words[0] in _OBJ_KEYWORDS for words in content) and any(words[0] == b"v" for words in content):
        return "obj"
    columns = [
        re.split(rb"[,;\s]+", line.strip())
        for line in lines
        if line.strip() and not line.lstrip().startswith((b"#", b"//"))
    ]
    if len(columns) > 1 and len(columns[0]) >= 3 and not any(_NUMBER.fullmatch(word) for word in columns[0]):
        columns = columns[1:]  # a CSV header naming the columns
    columns = [words for words in columns if not (len(words) == 1 and words[0].isdigit())]  # PTS point counts
    if columns and all(len(words) >= 3 and all(_NUMBER.fullmatch(word) for word in words) for words in columns):
        return "xyz"
    if extension == "obj" and any(words[0] == b"v" for words in content):
        return "obj"
    return None


def _looks_like_binary_stl(head: bytes) -> bool:
    """Whether the first records after the 84-byte header hold plausible float32 coordinates."""
    if len(head) < 84 + 50:
        return False
    (count,) = struct.unpack_from("<I", head, 80)
    records = min(count, (len(head) - 84) // 50, 16)
    if records == 0:
        return False
    for index in range(records):
        values = struct.unpack_from("<12f", head, 84 + 50 * index)
        if not all(math.isfinite(value) and abs(value) < 1e7 for value in values):
            return False
    return True


def _describe_unknown(text: str | None, extension: str) -> str:
    if text is not None and extension == "stl":
        return "it is a text file without the 'solid' and 'facet' lines of an ASCII STL"
    if text is not None and extension == "obj":
        return "it is a text file without the 'v' and 'f' lines of an OBJ"
    if text is not None:
        return "it is a text file in none of those formats"
    return "its bytes match none of those formats"
