"""The evtau ground station: runtime loop, vehicle links, maneuver, viser dashboard."""

__version__ = "0.1.0"
