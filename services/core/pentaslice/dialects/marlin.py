"""Marlin 2: the default dialect; its wording is the base class's."""

from __future__ import annotations

from pentaslice.dialects.base import Dialect


class Marlin(Dialect):
    name = "marlin"
    firmware = "Marlin"
