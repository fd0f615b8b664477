"""Progress arithmetic and the checkpoint file."""

import os
from pathlib import Path

import pytest

from pentaslice_agent.checkpoint import read_checkpoint, write_checkpoint
from pentaslice_agent.gcode import parse_gcode
from pentaslice_agent.progress import eta_s, progress_of
from pentaslice_contracts.farm import Checkpoint, Temperature

TEN_LAYERS = b";LAYER_COUNT:10\n" + b"".join(b";LAYER:%d\n;Z:%.1f\n" % (i, 0.2 * (i + 1)) + b"G1 X1\n" * 10
                                             for i in range(10))


def test_progress_counts_lines_and_layers() -> None:
    program = parse_gcode(TEN_LAYERS + b"; print_time_s = 1000\n")
    temperatures = {"T0": Temperature(actual=210.0, target=210.0)}
    progress = progress_of(program, 35, temperatures, active_s=350.0)
    assert (progress.line, progress.lines_total, progress.percent) == (35, 100, 35.0)
    assert (progress.layer, progress.layers_total) == (4, 10)
    assert progress.temperatures == temperatures
    assert progress.eta_s == pytest.approx(650.0)


@pytest.mark.parametrize(
    ("estimate", "done", "active_s", "expected"),
    [
        (1000.0, 0, 0.0, 1000.0),  # the file's word before any pace
        (1000.0, 2, 500.0, 980.0),  # too early to trust the pace
        (1000.0, 50, 1000.0, 1000.0),  # printing at half the estimated speed
        (1000.0, 50, 250.0, 250.0),  # twice as fast
        (None, 0, 0.0, None),
        (None, 50, 100.0, 100.0),  # the pace alone
        (None, 100, 100.0, 0.0),
    ],
)
def test_eta(estimate: float | None, done: int, active_s: float, expected: float | None) -> None:
    footer = b"; print_time_s = %g\n" % estimate if estimate else b""
    value = eta_s(parse_gcode(TEN_LAYERS + footer), done, active_s)
    assert value == (pytest.approx(expected) if expected is not None else None)


def test_an_empty_file_has_no_eta() -> None:
    assert progress_of(parse_gcode(b""), 0, {}, 0.0).eta_s is None


def test_the_checkpoint_file_is_replaced_whole(tmp_path: Path) -> None:
    path = tmp_path / "print.checkpoint.json"
    assert read_checkpoint(path) is None
    first, second = Checkpoint(line=10, layer=1, z_mm=0.2), Checkpoint(line=20, layer=2, z_mm=0.4)
    write_checkpoint(path, first)
    inode = os.stat(path).st_ino
    write_checkpoint(path, second)
    assert read_checkpoint(path) == second
    assert os.stat(path).st_ino != inode, "a new file renamed over the old, never rewritten in place"
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name], "no temporary file left behind"


def test_a_file_that_is_not_a_checkpoint_reads_as_none(tmp_path: Path) -> None:
    path = tmp_path / "print.checkpoint.json"
    path.write_text('{"line": "many"')
    assert read_checkpoint(path) is None
