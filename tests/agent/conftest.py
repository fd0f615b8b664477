"""Agent test fixtures shared across files: the live farm (real API, Redis, agents and simulators)."""

from test_daemon_live import farm  # noqa: F401 (a fixture, used by test_farm_live.py)
