"""Exports for other machines and viewers: layer stacks as SVG (``svg``), Common Layer Interface
(``cli_format``), PNG masks (``png``); and the browser preview's data (``preview``: a layer index into
the G-code, the model as STL).

Each exporter is a pure function from stage values to the bytes of one file. Import them from their
modules: this package imports nothing, so a slice (which needs only ``preview``) does not pay for
Pillow and the XML helpers at start-up.
"""
