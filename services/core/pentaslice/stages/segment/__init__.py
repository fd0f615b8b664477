"""``segment_branches``: a part becomes components, each printed with its own table orientation."""

from pentaslice.fiveaxis.segmentation import Segmentation
from pentaslice.stages.segment.stage import segment_branches

__all__ = ["Segmentation", "segment_branches"]
