"""One G-code command as Marlin's parser reads it: a letter (G, M or T), a number and parameters."""

from __future__ import annotations

import re
from dataclasses import dataclass

_WORD = re.compile(r"([A-Za-z])([-+]?(?:\d+\.?\d*|\.\d+))?")
_HEAD = re.compile(r"[GMTgmt]\d")


@dataclass(frozen=True, slots=True)
class Command:
    """``letter`` is "G", "M", "T" or "?" (not a command Marlin knows the form of).

    ``params`` maps upper-case letters to their value, or None for a bare letter; ``text`` is the
    whole command.
    """

    letter: str
    code: int
    params: dict[str, float | None]
    text: str

    def value(self, letter: str, default: float) -> float:
        found = self.params.get(letter)
        return default if found is None else found

    @property
    def rest(self) -> str:
        """The text after the command word: M117 and M118 take it as their message."""
        found = _WORD.match(self.text)
        rest = self.text[found.end():] if found is not None else ""
        return rest[1:] if rest[:1] == " " else rest


def parse_command(text: str) -> Command:
    if _HEAD.match(text) is None:
        return Command("?", -1, {}, text)
    words = _WORD.findall(text)
    letter, code = words[0]
    params: dict[str, float | None] = {}
    for name, number in words[1:]:
        params[name.upper()] = float(number) if number else None
    return Command(letter.upper(), int(float(code)), params, text)
