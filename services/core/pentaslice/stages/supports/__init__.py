"""Stage ``plan_supports``: where a placed part needs support, and the support's shape (columns or a tree)."""

from pentaslice.stages.supports.stage import plan_supports

__all__ = ["plan_supports"]
