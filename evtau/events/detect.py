"""Open any recording: :func:`open_source` picks the reader from the file's content or extension.

Content wins over the extension (magic bytes: HDF5, npy, zip/npz, AEDAT4, ROS 1 bag, ROS 2
sqlite3/mcap); text files and folders with ``events.txt`` are the RPG layout. ``"davis"`` or
``"davis:SERIAL"`` opens a live camera.
"""

from __future__ import annotations

import os

from evtau.events.errors import EventFileError
from evtau.events.source import EventSource

__all__ = ["FORMATS", "detect_format", "open_source"]

#: Format names and what they are.
FORMATS = {
    "rpg": "RPG Event Camera Dataset text (events.txt: t[s] x y p)",
    "npy": "numpy .npy, structured t/x/y/p or (N, 4)",
    "npz": "numpy .npz with t, x, y, p arrays",
    "hdf5": "HDF5, DSEC events/{t,x,y,p} + ms_to_idx or plain t, x, y, p",
    "aedat4": "AEDAT4 (iniVation DV), evtau's own bounded reader",
    "rosbag": "ROS 1 .bag / ROS 2 bag folder with dvs_msgs/EventArray, via rosbags",
    "davis": "live DAVIS camera, via dv-processing",
}

_MAGIC = (
    (b"\x89HDF\r\n\x1a\n", "hdf5"),
    (b"\x93NUMPY", "npy"),
    (b"PK\x03\x04", "npz"),
    (b"PK\x05\x06", "npz"),
    (b"#!AER-DAT4", "aedat4"),
    (b"#ROSBAG V2", "rosbag"),
    (b"\x89MCAP", "rosbag"),
    (b"SQLite format 3", "rosbag"),
)
_EXT = {
    ".txt": "rpg", ".csv": "rpg", ".npy": "npy", ".npz": "npz", ".h5": "hdf5", ".hdf5": "hdf5",
    ".hdf": "hdf5", ".aedat4": "aedat4", ".bag": "rosbag", ".db3": "rosbag", ".mcap": "rosbag",
}  # fmt: skip


def detect_format(path: str | os.PathLike[str]) -> str:
    """The format name (a key of :data:`FORMATS`) of ``path``; EventFileError if unknown."""
    path = os.fspath(path)
    if path == "davis" or path.startswith("davis:"):
        return "davis"
    if os.path.isdir(path):
        if os.path.isfile(os.path.join(path, "events.txt")):
            return "rpg"
        if os.path.isfile(os.path.join(path, "metadata.yaml")):
            return "rosbag"
        raise EventFileError(
            path, "", "a folder without events.txt (RPG) or metadata.yaml (ROS 2 bag)"
        )
    try:
        with open(path, "rb") as f:
            head = f.read(16)
    except OSError as exc:
        raise EventFileError(path, "", f"cannot open: {exc.strerror or exc}") from exc
    for magic, fmt in _MAGIC:
        if head.startswith(magic):
            return fmt
    ext = os.path.splitext(path)[1].lower()
    if ext in _EXT and _EXT[ext] not in ("rpg",):
        return _EXT[ext]  # the extension says binary; its reader will say what is wrong
    if not head:
        raise EventFileError(path, "", "the file is empty")
    if ext in _EXT or all(c in b"0123456789.-+eE \t\r\n#" or 32 <= c < 127 for c in head):
        return "rpg"
    raise EventFileError(
        path,
        "byte 0",
        f"unknown format (starts with {head[:8]!r}); expected one of {', '.join(FORMATS)}",
    )


def open_source(path: str | os.PathLike[str], **kwargs) -> EventSource:
    """Open a recording (or ``"davis[:SERIAL]"``) as an :class:`EventSource`.

    ``kwargs`` go to the reader: ``sensor_size``, ``chunk_events``, ``reorder_window_us``,
    ``reorder_max_events`` and reader-specific ones (``events_topic`` for bags, ``group`` for HDF5).
    """
    fmt = detect_format(path)
    path = os.fspath(path)
    if fmt == "rpg":
        from evtau.events.rpg import RpgSource

        return RpgSource(path, **kwargs)
    if fmt == "npy":
        from evtau.events.numpy_io import NpySource

        return NpySource(path, **kwargs)
    if fmt == "npz":
        from evtau.events.numpy_io import NpzSource

        return NpzSource(path, **kwargs)
    if fmt == "hdf5":
        from evtau.events.hdf5 import Hdf5Source

        return Hdf5Source(path, **kwargs)
    if fmt == "aedat4":
        from evtau.events.aedat4 import Aedat4Source

        return Aedat4Source(path, **kwargs)
    if fmt == "rosbag":
        from evtau.events.rosbag import RosbagSource

        return RosbagSource(path, **kwargs)
    from evtau.events.davis import DavisSource

    kwargs.pop("sensor_size", None)
    return DavisSource(path.partition(":")[2] or None, **kwargs)
