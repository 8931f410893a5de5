"""ROS 1 and ROS 2 bags with ``dvs_msgs/EventArray`` through ``rosbags`` (optional extra ``rosbag``).

``dvs_msgs`` (the rpg_dvs_ros driver's messages, used by the paper's setup) is not in rosbags'
stores, so it is registered from its ``.msg`` text (:data:`DVS_MSGS`). Topics are found by type:
``dvs_msgs/EventArray`` (events; sensor size from its width/height), ``sensor_msgs/Imu``,
``sensor_msgs/Image`` (frames) and ``sensor_msgs/CameraInfo`` (calibration). Event time is each
event's own ``ts``; IMU and frame time their header stamp.

rosbags decodes ``Event[]`` in Python, so bags read at a fraction of the binary formats' rate; convert
a bag to ``.npz``/``.h5`` once (``evtau convert``) to work with it at full speed.
Anything the decoder raises on a corrupt bag becomes :class:`~evtau.events.errors.EventFileError`
naming the topic and message index.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from evtau.events.errors import EventFileError
from evtau.events.ros1_records import check_ros1_bag
from evtau.events.source import Calibration, Chunk, EventSource, Frame, imu_from_rows

__all__ = ["DVS_MSGS", "RosbagSource", "dvs_typestore", "write_bag"]

#: The dvs_msgs definitions (rpg_dvs_ros), registered into a rosbags typestore.
DVS_MSGS = {
    "dvs_msgs/msg/Event": "uint16 x\nuint16 y\ntime ts\nbool polarity\n",
    "dvs_msgs/msg/EventArray": "std_msgs/Header header\nuint32 height\nuint32 width\ndvs_msgs/Event[] events\n",
}
_EVENTS, _IMU, _IMAGE, _INFO = (
    "dvs_msgs/msg/EventArray",
    "sensor_msgs/msg/Imu",
    "sensor_msgs/msg/Image",
    "sensor_msgs/msg/CameraInfo",
)
_INSTALL = 'ROS bags need the rosbags package: pip install "evtau[rosbag]"'


def dvs_typestore(ros2: bool = False):
    """A rosbags typestore (ROS 1 Noetic or ROS 2 Humble) with dvs_msgs registered."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)
    types = {}
    for name, text in DVS_MSGS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def _stamp_us(stamp) -> int:
    return int(stamp.sec) * 1_000_000 + int(stamp.nanosec) // 1000


def _short(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0][:300] if text else ''}"


class RosbagSource(EventSource):
    """A ROS 1 ``.bag`` or a ROS 2 bag folder (sqlite3 or mcap) holding dvs_msgs/EventArray.

    Args:
        path: the ``.bag`` file, the ROS 2 bag folder, or its ``.db3``/``.mcap`` file.
        events_topic: which EventArray topic; None → the only one (an error if several).
        sensor_size: (width, height); None → the first EventArray's width/height.
        **kwargs: ``chunk_events``, ``reorder_window_us``, ``reorder_max_events``.
    """

    def __init__(
        self, path, *, events_topic: str | None = None, sensor_size=None, **kwargs
    ) -> None:
        super().__init__(path, **kwargs)
        try:
            from rosbags.highlevel import AnyReader  # noqa: F401
        except ImportError:
            raise EventFileError(self.path, "", _INSTALL) from None
        p = Path(self.path)
        if p.suffix in (".db3", ".mcap") and p.parent.joinpath("metadata.yaml").exists():
            p = p.parent
        self._bag = p
        if not p.exists():
            raise EventFileError(self.path, "", "no such file or folder")
        self._reader = self._open()
        conns = self._reader.connections
        ev = [c for c in conns if c.msgtype == _EVENTS]
        if events_topic is not None:
            ev = [c for c in ev if c.topic == events_topic]
        if not ev:
            topics = ", ".join(sorted({f"{c.topic} ({c.msgtype})" for c in conns})) or "none"
            want = f"topic {events_topic}" if events_topic else "a dvs_msgs/EventArray topic"
            raise EventFileError(self.path, "", f"expected {want}, got {topics}")
        if len({c.topic for c in ev}) > 1:
            raise EventFileError(
                self.path,
                "",
                f"several event topics ({', '.join(sorted({c.topic for c in ev}))}); pass events_topic",
            )
        self.events_topic = ev[0].topic
        self._ev_conns = ev
        self._imu_conns = [c for c in conns if c.msgtype == _IMU]
        self._img_conns = [c for c in conns if c.msgtype == _IMAGE]
        info = [c for c in conns if c.msgtype == _INFO]
        self._imu = self._frames = None
        self._t_range: tuple[int, int] | None = None
        # first message: sensor size, and how bag (record) time relates to event time, for seeking
        first = next(self._messages(self._ev_conns, with_events=True), None)
        if first is None:
            raise EventFileError(self.path, self.events_topic, "the file holds no events")
        _, bag_ns, msg = first
        self._bag_minus_event_ns = bag_ns - (
            _stamp_us(msg.events[0].ts) * 1000 if msg.events else bag_ns
        )
        self.calibration = None
        size = (int(msg.width), int(msg.height))
        if info:
            ci = next(self._messages(info), None)
            if ci is not None:
                ci = ci[2]
                k = np.asarray(getattr(ci, "K", getattr(ci, "k", ())), dtype=np.float64)
                d = np.asarray(getattr(ci, "D", getattr(ci, "d", ())), dtype=np.float64)
                if k.size == 9 and k[0] > 0:
                    self.calibration = Calibration(k[0], k[4], k[2], k[5], tuple(map(float, d)))
                if not min(size) and ci.width and ci.height:
                    size = (int(ci.width), int(ci.height))
        if sensor_size is None and min(size) < 1:
            raise EventFileError(
                self.path,
                f"{self.events_topic} message 0",
                "EventArray has no width/height; pass sensor_size",
            )
        self.sensor_size = tuple(int(v) for v in (sensor_size or size))

    def _open(self):
        from rosbags.highlevel import AnyReader

        if self._bag.is_file():  # ROS 1: the record chain is checked before rosbags reads it
            check_ros1_bag(str(self._bag), self._bag.stat().st_size)
        try:
            reader = AnyReader(
                [self._bag], default_typestore=dvs_typestore(ros2=self._bag.is_dir())
            )
            reader.open()
        except Exception as exc:  # noqa: BLE001 - decoder boundary: any failure is bad input
            raise EventFileError(self.path, "", f"not a readable bag: {_short(exc)}") from exc
        return reader

    def _messages(self, conns, start_ns: int | None = None, with_events: bool = False):
        """(index, bag time ns, message) for ``conns``; decoder failures → EventFileError."""
        k = -1
        try:
            for k, (conn, t_ns, raw) in enumerate(
                self._reader.messages(connections=conns, start=start_ns)
            ):
                msg = self._reader.deserialize(raw, conn.msgtype)
                if with_events and not msg.events:
                    continue
                yield k, t_ns, msg
        except EventFileError:
            raise
        except Exception as exc:  # noqa: BLE001 - decoder boundary
            topic = conns[0].topic if conns else "?"
            raise EventFileError(
                self.path, f"{topic} message {k + 1}", f"cannot decode: {_short(exc)}"
            ) from exc

    def _chunks(self, start_t_us: int | None) -> Iterator[Chunk]:
        start_ns = None
        if start_t_us is not None:  # a second early: messages are stamped after their events
            start_ns = max(
                0,
                (start_t_us - self.reorder_window_us) * 1000
                + self._bag_minus_event_ns
                - 1_000_000_000,
            )
        topic = self.events_topic
        for k, _, msg in self._messages(self._ev_conns, start_ns, with_events=True):
            evs = msg.events
            n = len(evs)
            t = np.fromiter((e.ts.sec * 1_000_000 + e.ts.nanosec // 1000 for e in evs), np.int64, n)
            x = np.fromiter((e.x for e in evs), np.int64, n)
            y = np.fromiter((e.y for e in evs), np.int64, n)
            p = np.fromiter((e.polarity for e in evs), np.bool_, n)
            for i in range(0, n, self.chunk_events):
                s = slice(i, i + self.chunk_events)
                yield Chunk(
                    t[s], x[s], y[s], p[s], lambda j, k=k, i=i: f"{topic} message {k} event {i + j}"
                )

    @property
    def t_range_us(self) -> tuple[int, int]:
        if self._t_range is None:
            first = next(self._messages(self._ev_conns, with_events=True))[2]
            last = None
            for _, _, msg in self._messages(
                self._ev_conns, max(0, self._reader.end_time - 2_000_000_000), True
            ):
                last = msg
            last = last or first
            self._t_range = (_stamp_us(first.events[0].ts), _stamp_us(last.events[-1].ts))
        return self._t_range

    @property
    def imu(self) -> np.ndarray | None:
        if self._imu is None and self._imu_conns:
            rows = [
                (_stamp_us(m.header.stamp), m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z,
                 m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z)
                for _, _, m in self._messages(self._imu_conns[:1])
            ]  # fmt: skip
            self._imu = imu_from_rows(rows)
        return self._imu

    @property
    def frames(self) -> Sequence[Frame] | None:
        """Image messages of the first image topic, decoded into memory on first use."""
        if self._frames is None and self._img_conns:
            frames = []
            for k, _, m in self._messages(self._img_conns[:1]):
                channels = {"mono8": 1, "8UC1": 1, "bgr8": 3, "rgb8": 3, "mono16": 1}.get(
                    m.encoding
                )
                if channels is None:
                    raise EventFileError(
                        self.path,
                        f"{self._img_conns[0].topic} message {k}",
                        f"unsupported image encoding {m.encoding!r}",
                    )
                dtype = np.uint16 if m.encoding == "mono16" else np.uint8
                data = np.frombuffer(bytes(m.data), dtype)
                if data.size != m.height * m.width * channels:
                    raise EventFileError(
                        self.path,
                        f"{self._img_conns[0].topic} message {k}",
                        "image data does not match its size",
                    )
                shape = (m.height, m.width) if channels == 1 else (m.height, m.width, channels)
                frames.append(Frame(_stamp_us(m.header.stamp), data.reshape(shape)))
            self._frames = frames
        return self._frames

    def close(self) -> None:
        try:
            self._reader.close()
        except Exception:  # noqa: BLE001 - closing a broken bag must not mask the real error
            pass


def write_bag(
    path,
    packets,
    sensor_size: tuple[int, int],
    *,
    ros2: bool = False,
    imu: np.ndarray | None = None,
    frames: Sequence[Frame] = (),
    events_topic: str = "/dvs/events",
) -> None:
    """Write EVENT_DTYPE packets (one EventArray each), IMU samples and mono8 frames to a bag.

    ROS 1 writes a ``.bag`` file; ROS 2 a bag folder (sqlite3). Used by tests and the benchmark.
    """
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import Writer as Writer2

    ts = dvs_typestore(ros2)
    T = ts.types["builtin_interfaces/msg/Time"]
    Header = ts.types["std_msgs/msg/Header"]
    Event, EventArray = ts.types["dvs_msgs/msg/Event"], ts.types["dvs_msgs/msg/EventArray"]
    Imu, Vec3, Quat = (
        ts.types[_IMU],
        ts.types["geometry_msgs/msg/Vector3"],
        ts.types["geometry_msgs/msg/Quaternion"],
    )
    Image = ts.types[_IMAGE]
    serialize = ts.serialize_cdr if ros2 else ts.serialize_ros1

    def stamp(t_us: int):
        return T(sec=int(t_us) // 1_000_000, nanosec=(int(t_us) % 1_000_000) * 1000)

    def header(t_us: int, seq: int):
        if ros2:
            return Header(stamp=stamp(t_us), frame_id="dvs")
        return Header(seq=seq, stamp=stamp(t_us), frame_id="dvs")

    writer = Writer2(os.fspath(path), version=9) if ros2 else Writer1(os.fspath(path))
    with writer:
        ce = writer.add_connection(events_topic, EventArray.__msgtype__, typestore=ts)
        records = []
        for seq, pk in enumerate(packets):
            evs = [
                Event(x=int(e["x"]), y=int(e["y"]), ts=stamp(e["t"]), polarity=bool(e["p"]))
                for e in pk
            ]
            msg = EventArray(
                header=header(pk["t"][-1], seq),
                height=sensor_size[1],
                width=sensor_size[0],
                events=evs,
            )
            records.append((int(pk["t"][-1]), ce, serialize(msg, EventArray.__msgtype__)))
        if imu is not None:
            ci = writer.add_connection("/dvs/imu", Imu.__msgtype__, typestore=ts)
            for seq, s in enumerate(imu):
                m = Imu(
                    header=header(s["t"], seq),
                    orientation=Quat(x=0.0, y=0.0, z=0.0, w=1.0),
                    orientation_covariance=np.zeros(9),
                    angular_velocity=Vec3(*map(float, s["gyro"])),
                    angular_velocity_covariance=np.zeros(9),
                    linear_acceleration=Vec3(*map(float, s["acc"])),
                    linear_acceleration_covariance=np.zeros(9),
                )
                records.append((int(s["t"]), ci, serialize(m, Imu.__msgtype__)))
        if frames:
            cf = writer.add_connection("/dvs/image_raw", Image.__msgtype__, typestore=ts)
            for seq, f in enumerate(frames):
                img = np.ascontiguousarray(f.image, dtype=np.uint8)
                m = Image(
                    header=header(f.t_us, seq), height=img.shape[0], width=img.shape[1], encoding="mono8",
                    is_bigendian=0, step=img.shape[1], data=img.ravel(),
                )  # fmt: skip
                records.append((int(f.t_us), cf, serialize(m, Image.__msgtype__)))
        for t_us, conn, data in sorted(records, key=lambda r: r[0]):
            writer.write(conn, t_us * 1000, data)
