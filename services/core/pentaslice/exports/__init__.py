"""Exports for other machines and viewers: layer stacks as SVG, Common Layer Interface, PNG masks;
and the browser preview's data (``preview``: a layer index into the G-code, the model as STL).

Each exporter is a pure function from stage values to the bytes of one file.
"""

from pentaslice.exports.cli_format import layers_to_cli
from pentaslice.exports.png import layers_to_png_zip
from pentaslice.exports.svg import layers_to_svg, layers_to_svg_pages

__all__ = ["layers_to_cli", "layers_to_png_zip", "layers_to_svg", "layers_to_svg_pages"]
