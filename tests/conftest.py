"""Fixtures shared by every test folder."""

from pathlib import Path

import pytest

MODELS = Path(__file__).resolve().parents[1].parent / "shared" / "models"
"""The shared real-world test models (``../shared/models`` from the repository root); never copied."""


@pytest.fixture
def models_dir() -> Path:
    """MODELS, or a skip when the shared models are not on this machine."""
    if not MODELS.is_dir():
        pytest.skip(f"shared test models not found at {MODELS}")
    return MODELS
