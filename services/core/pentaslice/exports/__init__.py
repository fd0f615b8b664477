"""Layer-stack exports for other machines and viewers: SVG, Common Layer Interface, PNG masks.

Each exporter is a pure function from a ``LayerStack`` to the bytes of one file.
"""

from pentaslice.exports.cli_format import layers_to_cli
from pentaslice.exports.png import layers_to_png_zip
from pentaslice.exports.svg import layers_to_svg, layers_to_svg_pages

__all__ = ["layers_to_cli", "layers_to_png_zip", "layers_to_svg", "layers_to_svg_pages"]
