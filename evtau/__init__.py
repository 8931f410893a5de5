"""evtau: event-based line tracking and intrinsic-tau guidance (pure computation).

This package never imports the ground station, viser or mavsdk.
"""

__version__ = "0.1.0"
