"""Stage ``choose_orientation``: the build direction of a part from support, time, surface, stability and strength."""

from pentaslice.stages.orient.model import OrientationResult, OrientationScore
from pentaslice.stages.orient.parts import OrientedModel, orient_parts
from pentaslice.stages.orient.presets import PRESET_WEIGHTS
from pentaslice.stages.orient.stage import choose_orientation, score_orientation

__all__ = [
    "PRESET_WEIGHTS",
    "OrientationResult",
    "OrientationScore",
    "OrientedModel",
    "choose_orientation",
    "orient_parts",
    "score_orientation",
]
