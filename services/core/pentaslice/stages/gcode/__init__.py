"""Stage ``write_gcode``: toolpaths -> G-code text for a firmware dialect, with a print-time estimate."""

from pentaslice.stages.gcode.estimate import Estimate
from pentaslice.stages.gcode.fiveaxis import ComponentPose, component_poses
from pentaslice.stages.gcode.templates import TEMPLATE_VARIABLES
from pentaslice.stages.gcode.writer import GcodeProgram, write_gcode

__all__ = ["TEMPLATE_VARIABLES", "ComponentPose", "Estimate", "GcodeProgram", "component_poses", "write_gcode"]
