"""Whitespace-separated numeric tables (text point clouds, ASCII PLY and PCD bodies), parsed in one pass.

The values of all lines are converted by one ``np.fromstring`` call, and words per line and
comment lines are found with array operations on the bytes, so a 200k-line file takes a fraction
of a second. Only when something is wrong is the file walked line by line, to name the bad line.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from pentaslice.geometry.types import FloatArray, IntArray
from pentaslice_contracts.errors import InputError

BoolArray = np.ndarray[tuple[int], np.dtype[np.bool_]]


@dataclass(frozen=True)
class TextLines:
    """Lines of a text file: ``lines`` (k,) bytes without line ends, ``numbers`` (k,) int64 1-based
    line numbers in the file (for messages), ``words`` (k,) int64 whitespace-separated words on each."""

    lines: list[bytes]
    numbers: IntArray
    words: IntArray

    def __len__(self) -> int:
        return len(self.lines)

    def select(self, index: IntArray | slice) -> TextLines:
        if isinstance(index, slice):
            return TextLines(self.lines[index], self.numbers[index], self.words[index])
        return TextLines([self.lines[i] for i in index], self.numbers[index], self.words[index])


def text_lines(data: bytes, first_number: int = 1) -> TextLines:
    """Every line of ``data``, the first numbered ``first_number``."""
    lines = data.splitlines()
    words, _ = _words(lines)
    return TextLines(lines, np.arange(first_number, first_number + len(lines), dtype=np.int64), words)


def content_lines(data: bytes, first_number: int = 1) -> TextLines:
    """The lines of ``data`` that are neither blank nor comments (first word starting ``#`` or ``//``)."""
    lines = data.splitlines()
    words, comment = _words(lines)
    keep = np.flatnonzero((words > 0) & ~comment)
    numbers = keep + first_number
    if len(keep) == len(lines):
        return TextLines(lines, numbers, words)
    return TextLines([lines[i] for i in keep], numbers, words[keep])


def _words(lines: list[bytes]) -> tuple[IntArray, BoolArray]:
    """(words per line, whether the line's first word starts a comment), each (len(lines),)."""
    chars = np.frombuffer(b"\n".join(lines) + b"\n", dtype=np.uint8)
    blank = chars <= ord(" ")  # space, tab, line ends; other control bytes fail the number parse anyway
    starts = np.flatnonzero(~blank & np.concatenate([[True], blank[:-1]]))
    line_of_word = np.searchsorted(np.flatnonzero(chars == ord("\n")), starts, side="right")
    words = np.bincount(line_of_word, minlength=len(lines)).astype(np.int64)
    opens_line = np.concatenate([[True], line_of_word[1:] != line_of_word[:-1]])[: len(starts)]
    first = starts[opens_line]  # the first word of every line that has one; chars ends in a newline
    comment = np.zeros(len(lines), dtype=bool)
    comment[line_of_word[opens_line]] = (chars[first] == ord("#")) | (
        (chars[first] == ord("/")) & (chars[first + 1] == ord("/"))
    )
    return words, comment


def is_number(word: bytes | str) -> bool:
    try:
        float(word)
    except ValueError:
        return False
    return True


def numeric_table(name: str, text: TextLines, columns: int | None) -> FloatArray:
    """(len(text), columns) float64 values of whitespace-separated lines.

    columns: the values every line must hold; None takes the first line's count. Raises InputError
    naming the first line with another count or with a value that is not a number.
    """
    if not len(text):
        return np.zeros((0, columns or 0), dtype=np.float64)
    expected = int(text.words[0]) if columns is None else columns
    wrong = np.flatnonzero(text.words != expected)
    if len(wrong):
        index = int(wrong[0])
        raise InputError(
            f"{name} is malformed: line {int(text.numbers[index])} holds {int(text.words[index])} values,"
            f" expected {expected}"
        )
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        try:
            values = np.fromstring(b"\n".join(text.lines), dtype=np.float64, sep=" ")
        except (ValueError, DeprecationWarning):
            values = np.zeros(0)
    if values.size != expected * len(text):
        raise _first_non_number(name, text)
    return values.reshape(len(text), expected)


def _first_non_number(name: str, text: TextLines) -> InputError:
    for line, number in zip(text.lines, text.numbers, strict=True):
        for word in line.split():
            # fromstring refuses the digit separators that float() allows.
            if not is_number(word) or b"_" in word:
                shown = word.decode("utf-8", errors="replace")[:40]
                return InputError(f"{name} is malformed: line {int(number)} holds {shown!r}, which is not a number")
    return InputError(f"{name} is malformed: it holds a value that is not a number")
