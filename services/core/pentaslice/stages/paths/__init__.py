"""Stage ``plan_paths``: layer areas -> ordered walls, gap fill, skins, infill and travels."""

from pentaslice.stages.paths.plan import plan_paths

__all__ = ["plan_paths"]
