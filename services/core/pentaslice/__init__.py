"""Pentaslice core: the pure geometry pipeline (load, slice, plan paths, write G-code)."""

__version__ = "0.1.0"
