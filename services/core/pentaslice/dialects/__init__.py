"""Firmware dialects: small classes that format G-code words, looked up by the profile's dialect name."""

from __future__ import annotations

from pentaslice.dialects.base import Dialect
from pentaslice.dialects.klipper import Klipper
from pentaslice.dialects.marlin import Marlin
from pentaslice.dialects.reprapfirmware import RepRapFirmware
from pentaslice_contracts.errors import SettingsError

DIALECTS: dict[str, type[Dialect]] = {
    Marlin.name: Marlin,
    RepRapFirmware.name: RepRapFirmware,
    Klipper.name: Klipper,
}


def dialect_for(name: str) -> Dialect:
    """The dialect object for a profile's ``dialect`` name (``marlin``, ``reprapfirmware``, ``klipper``)."""
    try:
        return DIALECTS[name]()
    except KeyError:
        raise SettingsError(f"unknown G-code dialect '{name}'; known: {', '.join(DIALECTS)}") from None


__all__ = ["DIALECTS", "Dialect", "Klipper", "Marlin", "RepRapFirmware", "dialect_for"]
