"""HFRR Dashboard: simulated and real High Frequency Reciprocating Rig control service."""

from server import _jit_cache

_jit_cache.configure()

__version__ = "0.1.0"
