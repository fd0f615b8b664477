"""sniff_format: every supported format from its first bytes, and clear refusals for the rest."""

import io
import random
import struct
import subprocess
import sys
import zipfile

import pytest

from pentaslice_contracts.errors import InputError
from pentaslice_contracts.formats import MESH_FORMATS, POINT_CLOUD_FORMATS, SNIFF_BYTES, sniff_format

TRIANGLE = ((0.0, 0.0, 0.0), (10.0, 0.0, 0.0), (0.0, 10.0, 0.0))
REFUSAL = "is not a supported mesh (STL, OBJ, PLY, 3MF)"


def binary_stl(triangles: int = 1, header: bytes = b"pentaslice test") -> bytes:
    record = struct.pack("<12fH", 0.0, 0.0, 1.0, *(c for corner in TRIANGLE for c in corner), 0)
    return header.ljust(80, b" ") + struct.pack("<I", triangles) + record * triangles


def ascii_stl() -> bytes:
    corners = "".join(f"      vertex {x} {y} {z}\n" for x, y, z in TRIANGLE)
    facet = f"  facet normal 0 0 1\n    outer loop\n{corners}    endloop\n  endfacet\n"
    return f"solid part\n{facet}endsolid part\n".encode()


def three_mf(parts: dict[str, bytes]) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, content in parts.items():
            archive.writestr(name, content)
    return buffer.getvalue()


OBJ = b"# exported\no part\nv 0 0 0\nv 10 0 0\nv 0 10 0\nf 1 2 3\n"
PLY = b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
PCD = b"# .PCD v0.7 - Point Cloud Data\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nDATA binary\n\x00\x01"
MODEL_3MF = {"[Content_Types].xml": b"<Types/>", "3D/3dmodel.model": b"<model unit='millimeter'/>"}


@pytest.mark.parametrize(
    ("name", "head", "expected"),
    [
        ("part.stl", binary_stl(), "stl"),
        ("part.stl", ascii_stl(), "stl"),
        ("part.STL", binary_stl(header=b"solid made by a CAD tool that writes binary"), "stl"),
        ("upload", binary_stl(20), "stl"),
        ("part.obj", OBJ, "obj"),
        ("upload", OBJ, "obj"),
        ("part.ply", PLY, "ply"),
        ("part.ply", PLY.replace(b"\n", b"\r\n"), "ply"),
        ("part.3mf", three_mf(MODEL_3MF), "3mf"),
        ("upload.zip", three_mf(MODEL_3MF), "3mf"),
        ("scan.xyz", b"# x y z\n1.0 2.0 3.0\n4 5 6\n-1e-3,2.5,7\n", "xyz"),
        ("scan.pcd", PCD, "pcd"),
    ],
)
def test_sniffs_every_supported_format(name: str, head: bytes, expected: str) -> None:
    assert sniff_format(name, head) == expected
    assert expected in MESH_FORMATS + POINT_CLOUD_FORMATS


def test_content_wins_over_the_extension() -> None:
    assert sniff_format("misnamed.stl", PLY) == "ply"
    assert sniff_format("misnamed.ply", ascii_stl()) == "stl"


def test_only_the_head_is_needed_even_when_it_cuts_a_line_or_a_character() -> None:
    big_obj = OBJ + "".join(f"v {i} {i}.5 0 # é\n" for i in range(2000)).encode()
    cut = big_obj[:SNIFF_BYTES]
    assert sniff_format("big.obj", cut) == "obj"
    assert sniff_format("big.obj", big_obj[: big_obj.index("é".encode()) + 1]) == "obj"


@pytest.mark.parametrize(
    ("name", "head", "reason"),
    [
        ("empty.stl", b"", "the file is empty"),
        ("photo.png", b"\x89PNG\r\n\x1a\n" + bytes(200), "PNG image"),
        ("photo.stl", b"\x89PNG\r\n\x1a\n" + bytes(200), "PNG image"),
        ("model.stl.gz", b"\x1f\x8b\x08\x00" + bytes(100), "gzip"),
        ("archive.zip", three_mf({"readme.txt": b"hello"}), "zip archive"),
        ("notes.txt", b"Dear printer,\nplease print my boat.\n", "text file"),
        ("notes.stl", b"Dear printer,\nplease print my boat.\n", "ASCII STL"),
        ("part.step", b"ISO-10303-21;\nHEADER;\n", "STEP"),
        ("noise.bin", random.Random(2).randbytes(4096), "match none"),
    ],
)
def test_refuses_everything_else_with_a_reason(name: str, head: bytes, reason: str) -> None:
    with pytest.raises(InputError) as caught:
        sniff_format(name, head)
    message = str(caught.value)
    assert message.startswith(f"{name} {REFUSAL}")
    assert reason in message
    assert "\n" not in message


def test_binary_stl_without_extension_needs_plausible_coordinates() -> None:
    garbage = bytearray(binary_stl(4))
    garbage[84 + 12 : 84 + 16] = struct.pack("<f", float("nan"))
    with pytest.raises(InputError):
        sniff_format("upload", bytes(garbage))
    assert sniff_format("upload.stl", bytes(garbage)) == "stl"  # the parser reports what is wrong


def test_formats_module_needs_no_numpy() -> None:
    code = "import sys, pentaslice_contracts.formats; sys.exit('numpy' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0
