"""The printer agent: one per printer host, between the farm API and a Marlin printer on a serial port.

The serial half is pure where it can be: ``responses`` (what a firmware line means), ``protocol``
(numbering, checksums, flow control, resends, timeouts), ``job`` (what to send next: the file, polls,
pause/park/resume/cancel sequences), ``watchdog`` (host-side temperature checks), ``gcode`` and
``firmware`` (parsing). ``transport`` is the one I/O seam and ``streamer`` the loop that joins them.
"""

__version__ = "0.1.0"
