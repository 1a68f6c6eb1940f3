"""HFRR Dashboard: simulated and real High Frequency Reciprocating Rig control service."""

__version__ = "0.1.0"
