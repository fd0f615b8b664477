"""Pentaslice's virtual printer: a Marlin-like five-axis firmware simulator on a pseudo-terminal.

:class:`Firmware` is the pure firmware (bytes in, replies out, simulated time passed in);
:class:`PtyPrinter` serves it on a pty; :mod:`pentaslice_sim.testing` starts one for tests.
"""

from pentaslice_sim.faults import FaultPlan
from pentaslice_sim.firmware import Firmware, FirmwareConfig
from pentaslice_sim.pty_server import PtyPrinter, SimOptions, read_trace
from pentaslice_sim.wire import checksum, with_checksum

__all__ = [
    "FaultPlan",
    "Firmware",
    "FirmwareConfig",
    "PtyPrinter",
    "SimOptions",
    "checksum",
    "read_trace",
    "with_checksum",
]
