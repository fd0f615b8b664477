"""Objective weights of each preset and the natural scales objectives are normalised by."""

from __future__ import annotations

from pentaslice_contracts.settings import OrientSettings

PRESET_WEIGHTS: dict[str, dict[str, float]] = {
    # Support dominates; the small terms only break near-ties (equal support, e.g. several flat bases).
    "min-support": {"support": 1.0, "contact": 0.01, "time": 0.005, "stability": 0.005},
    "fastest": {"time": 1.0, "support": 0.1, "stability": 0.02},
    "best-surface": {"surface": 1.0, "support": 0.2, "contact": 0.2, "stability": 0.02},
    "strongest": {"strength": 1.0, "support": 0.2, "stability": 0.02},
}


def weights_for(settings: OrientSettings) -> dict[str, float]:
    """orient.weights when given, else the preset's weights."""
    return dict(settings.weights) if settings.weights is not None else dict(PRESET_WEIGHTS[settings.preset])
