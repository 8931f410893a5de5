"""The one exception type every event source raises for bad input.

Every reader in :mod:`evtau.events` turns whatever goes wrong with a file (truncated, corrupt, wrong
columns, unknown polarity encoding, time running backwards, pixels outside the sensor, empty) into
an :class:`EventFileError` whose message names the file and the position: a line number and byte
offset for text, an event index (and dataset) for binary layouts, a message index for bags.
Catching ``EventFileError`` (or its base ``ValueError``) is therefore enough to keep a running loop
alive on bad input. A live camera that cannot be opened raises :class:`CameraUnavailable`, a
subclass, so the same ``except`` covers it.
"""

from __future__ import annotations

import os

__all__ = ["CameraUnavailable", "EventFileError"]


class EventFileError(ValueError):
    """Bad or unreadable event data.

    Attributes:
        path: the file (or device) the data came from.
        position: where in it, e.g. ``"line 12 (byte 301)"``, ``"event 4096"``, ``""`` if unknown.
        reason: what is wrong, without the location.
    """

    def __init__(self, path: str | os.PathLike[str], position: str, reason: str) -> None:
        self.path = os.fspath(path)
        self.position = position
        self.reason = reason
        where = f"{self.path}, {position}" if position else self.path
        super().__init__(f"{where}: {reason}")

    def __reduce__(self):  # keep pickling (multiprocessing, pytest-xdist) working
        return (type(self), (self.path, self.position, self.reason))


class CameraUnavailable(EventFileError):
    """A live camera could not be opened: package missing, no device attached, device busy."""

    def __init__(self, device: str, reason: str) -> None:
        super().__init__(device, "", reason)

    def __reduce__(self):
        return (type(self), (self.path, self.reason))
