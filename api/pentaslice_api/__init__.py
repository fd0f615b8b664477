"""Pentaslice HTTP API: uploads, jobs, progress events, artifacts and tokens.

Depends on pentaslice_contracts and pentaslice_store only; stage tasks are queued by name.
"""

from pentaslice_api.app import create_app
from pentaslice_api.config import ApiConfig

__all__ = ["ApiConfig", "create_app"]
