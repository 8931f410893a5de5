"""The ground end of the link: a vehicle whose loop runs onboard, as the dashboard sees a runtime.

:class:`RemoteRuntime` has the part of :class:`~groundstation.runtime.Runtime` the dashboard
uses: ``latest`` snapshots (assembled from the onboard messages, codec.py), the camera and
configuration (asked once from ``evtau/<name>/info``), and the intents, each sent as a query
whose reply says whether the vehicle accepted it. It computes nothing: every decision is onboard.

While no state arrives for :data:`STALE_S`, or as soon as the onboard process's liveliness token
goes, the snapshots say the onboard link is lost (the dashboard shows it in red) and the vehicle's
state is marked as not fresh.
"""

from __future__ import annotations

import collections
import dataclasses
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numpy as np

from evtau._configbase import build
from evtau.config import Config, GuidanceConfig
from evtau.events.dtype import EVENT_DTYPE
from evtau.geometry.camera import Camera
from groundstation.link import codec
from groundstation.link.session import check_name, key, undeclare_all
from groundstation.snapshots import GapSample, Latest, LineView, Rates, Snapshot
from groundstation.vehicles.base import MessageLog

__all__ = ["STALE_S", "RemoteRuntime"]

STALE_S = 0.4
"""No state from onboard for this long (12 of its 30 a second missing): the onboard link is
lost. Shown in the browser within a second of the onboard process's death, with the text
panel's update and the browser's drawing on a loaded computer."""

HEARTBEAT_S = 0.1
INTENT_TIMEOUT_S = 10.0


@dataclasses.dataclass
class _Source:
    """What the dashboard asks of the event source: whether its clock is the world's (a camera
    on a vehicle) or a simulation's, as onboard says."""

    camera: Camera
    live: bool = True


@dataclasses.dataclass
class _Recorder:
    status: str


class _NoVehicle:
    """The vehicle is onboard: nothing to close here."""

    def close(self) -> None:
        pass


class RemoteRuntime:
    """One onboard vehicle ``name`` seen through ``session`` (see the module docstring)."""

    paced = True

    def __init__(
        self,
        session,
        name: str,
        *,
        token: str | None = None,
        info_timeout_s: float = 10.0,
    ) -> None:
        self.session = session
        self.name = check_name(name)
        self.token = token
        self.info = self._ask_info(info_timeout_s)
        try:
            self.config: Config = build(Config, self.info["config"], {"": f"onboard {name!r}"})
            cam = self.info["camera"]
            # the vehicle's lens without its distortion: the event images it sends are
            # undistorted already (onboard.py), so on the ground the camera is its pinhole
            self.lens_distortion = tuple(float(d) for d in cam["distortion"])
            self.camera = Camera(
                int(cam["width"]),
                int(cam["height"]),
                *(float(cam[k]) for k in ("fx", "fy", "cx", "cy")),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise codec.LinkError(f"onboard {name!r} info: {exc}") from None
        self.guidance: GuidanceConfig = self.config.guidance
        self.patterns: list[str] = list(self.info.get("patterns") or [])
        self.world: dict[str, Any] = {
            k: codec.array_from_wire(v, f"info.world.{k}")
            for k, v in (self.info.get("world") or {}).items()
        }
        self.source = _Source(self.camera, live=bool(self.info.get("live", True)))
        self.vehicle = _NoVehicle()
        self.recorder: _Recorder | None = None
        self.log = MessageLog()
        """Messages of this side (shown with the onboard ones)."""
        self.latest: Latest[Snapshot] = Latest()
        self.intent_rtt_ms: collections.deque[float] = collections.deque(maxlen=1000)
        self.snapshot_delay_ms: collections.deque[float] = collections.deque(maxlen=1000)
        """Onboard publish → ground receipt of each state, ms (wall clocks: one computer)."""
        self.bytes_received = collections.Counter()
        self.lost_reason = ""
        """Why the onboard link is lost ("" while it is up)."""
        self._lock = threading.Lock()
        self._last_state_at = time.monotonic()
        self._seq = 0
        self._counts: np.ndarray | None = None
        self._lines: tuple[LineView, np.ndarray | None, np.ndarray] | None = None
        self._gaps: collections.deque[GapSample] = collections.deque(maxlen=4000)
        self._trail: collections.deque[np.ndarray] = collections.deque(maxlen=2000)
        self._messages: collections.deque[str] = collections.deque(maxlen=100)
        self._messages_total = 0
        self._last: Snapshot | None = None
        self._pool = ThreadPoolExecutor(2, thread_name_prefix=f"evtau-{name}-intent")
        self._urgent = ThreadPoolExecutor(1, thread_name_prefix=f"evtau-{name}-abort")
        self._stop = threading.Event()
        self._decl: list[Any] = []
        self._thread = threading.Thread(target=self._watch, name=f"evtau-{name}-link", daemon=True)

    # ------------------------------------------------------------------ lifecycle
    def _ask_info(self, timeout_s: float) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        last = "no reply"
        while time.monotonic() < deadline:
            for reply in self.session.get(key(self.name, "info"), timeout=1.0):
                if reply.ok is not None:
                    return codec.decode(bytes(reply.ok.payload.to_bytes()), "info")
                last = str(reply.err.payload.to_string())
            time.sleep(0.2)
        raise OSError(f"no onboard vehicle {self.name!r} answered within {timeout_s:g} s ({last})")

    def start(self) -> None:
        s, n = self.session, self.name
        for what, fn in (
            ("image", self._on_image),
            ("lines", self._on_lines),
            ("gaps", self._on_gaps),
            ("messages", self._on_messages),
            ("state", self._on_state),
        ):
            self._decl.append(s.declare_subscriber(key(n, what), _guarded(self, what, fn)))
        self._decl.append(
            s.liveliness().declare_subscriber(key(n, "alive"), self._on_alive, history=True)
        )
        self._heartbeat = s.declare_publisher(key(n, "ground"))
        self._decl.append(self._heartbeat)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout)
        undeclare_all(self._decl)
        self._pool.shutdown(wait=False, cancel_futures=True)
        self._urgent.shutdown(wait=False, cancel_futures=True)

    # ------------------------------------------------------------------ receiving
    def _on_image(self, payload: bytes) -> None:
        msg = codec.decode(payload, "image")
        counts = codec.counts_from_image(msg.get("counts"), (self.camera.height, self.camera.width))
        with self._lock:
            self._counts = counts

    def _on_lines(self, payload: bytes) -> None:
        lines = codec.lines_from_wire(codec.decode(payload, "lines"))
        with self._lock:
            self._lines = lines

    def _on_gaps(self, payload: bytes) -> None:
        reset, samples = codec.gaps_from_wire(codec.decode(payload, "gaps"))
        with self._lock:
            if reset:
                self._gaps.clear()
            self._gaps.extend(samples)

    def _on_messages(self, payload: bytes) -> None:
        msg = codec.decode(payload, "messages")
        new = [str(m) for m in msg.get("new") or []]
        with self._lock:
            self._messages.extend(new)
            self._messages_total += len(new)

    def _on_state(self, payload: bytes) -> None:
        msg = codec.decode(payload, "state")
        try:
            vehicle = codec.state_from_wire(msg["vehicle"])
            state, reason, t_m, main_gap = msg["maneuver"]
            checks = codec.checks_from_wire(msg["checks"])
            rates = codec.rates_from_wire(msg["rates"])
            trail = codec.array_from_wire(msg["trail"], "state.trail")
            guidance = msg["guidance"]
            t = float(msg["t"])
        except (KeyError, TypeError, ValueError) as exc:
            raise codec.LinkError(f"state: missing or bad field {exc}") from None
        if isinstance(wall := msg.get("wall"), float):
            self.snapshot_delay_ms.append((time.time() - wall) * 1e3)
        try:
            self.guidance = dataclasses.replace(self.guidance, **guidance)
        except (TypeError, ValueError) as exc:
            self.log.add("warning", f"onboard {self.name!r} guidance not shown: {exc}")
        rec = msg.get("recorder")
        self.recorder = _Recorder(str(rec)) if rec is not None else None
        ground = msg.get("ground") or {}
        with self._lock:
            if msg.get("trail_reset", True):
                self._trail.clear()
            if trail is not None:
                self._trail.extend(trail.reshape(-1, 3))
            self._last_state_at = time.monotonic()
            self.lost_reason = ""
            snap = self._assemble(
                t=t,
                vehicle=vehicle,
                maneuver_state=str(state),
                maneuver_reason=str(reason),
                checks=checks,
                t_maneuver=float(t_m),
                main_gap=int(main_gap),
                command=np.asarray(msg.get("command", np.zeros(4)), float),
                rates=rates,
                goal_pose=codec.array_from_wire(msg.get("goal_pose"), "state.goal_pose"),
                velocity_bias=np.asarray(msg.get("velocity_bias", np.zeros(3)), float),
                tilt_bias_deg=np.asarray(msg.get("tilt_bias_deg", np.zeros(2)), float),
                onboard_link="" if ground.get("ok", True) else "the onboard side lost the ground",
            )
        self.latest.put(snap)

    def _on_alive(self, sample) -> None:
        if str(sample.kind).endswith("DELETE"):
            self._lose("the onboard process is gone (its liveliness token was dropped)")

    # ------------------------------------------------------------------ snapshots
    def _assemble(self, **kw: Any) -> Snapshot:
        """A snapshot of the newest of each message (call with the lock held)."""
        for m in self.log.drain():
            self._messages.append(f"[{m.severity}] {m.text} (ground)")
            self._messages_total += 1
        lines, goal, cands = self._lines or (
            LineView(np.zeros((0, 2)), np.zeros(0, bool), np.zeros(0)),
            None,
            np.zeros((0, 2)),
        )
        counts = self._counts
        t_us = int(kw["t"] * 1e6)
        events = (
            codec.events_from_counts(counts, t_us, EVENT_DTYPE)
            if counts is not None
            else np.zeros(0, EVENT_DTYPE)
        )
        self._seq += 1
        snap = Snapshot(
            seq=self._seq,
            recent_events=events,
            lines=lines,
            goal_lines_px=goal,
            gap_history=tuple(self._gaps),
            messages=tuple(self._messages),
            messages_total=self._messages_total,
            candidates_px=cands,
            trail=np.array(self._trail) if self._trail else np.zeros((0, 3)),
            **kw,
        )
        self._last = snap
        return snap

    def _lose(self, why: str) -> None:
        with self._lock:
            if self.lost_reason == why:
                return
            self.lost_reason = why
            last = self._last
            if last is None:
                return
            age = time.monotonic() - self._last_state_at
            vehicle = dataclasses.replace(
                last.vehicle, link_ok=False, telemetry_age_s=max(age, last.vehicle.telemetry_age_s)
            )
            kw = {
                f.name: getattr(last, f.name)
                for f in dataclasses.fields(Snapshot)
                if f.name
                not in {
                    "seq",
                    "recent_events",
                    "lines",
                    "goal_lines_px",
                    "gap_history",
                    "messages",
                    "messages_total",
                    "candidates_px",
                    "trail",
                }
            }
            kw.update(vehicle=vehicle, onboard_link=why, rates=Rates())
            snap = self._assemble(**kw)
        self.latest.put(snap)

    def _watch(self) -> None:
        while not self._stop.is_set():
            try:
                self._heartbeat.put(codec.encode({"wall": time.time()}))
            except Exception as exc:  # noqa: BLE001 - a closed session: the watch ends with it
                if self._stop.is_set():
                    return
                self.log.add("error", f"link heartbeat: {exc!r}")
            age = time.monotonic() - self._last_state_at
            if age > STALE_S:
                self._lose(f"no state from onboard {self.name!r} for {age:.1f} s")
            self._stop.wait(HEARTBEAT_S)

    # ------------------------------------------------------------------ intents
    def _query(self, op: str, *args: Any, timeout: float = INTENT_TIMEOUT_S, **kwargs: Any) -> Any:
        payload = codec.encode(
            {
                "op": op,
                "args": list(args),
                "kwargs": kwargs,
                "token": self.token,
                "sent": time.time(),
            }
        )
        t0 = time.perf_counter()
        for reply in self.session.get(key(self.name, "intent"), payload=payload, timeout=timeout):
            if reply.ok is None:
                raise ValueError(f"{op}: onboard {self.name!r}: {reply.err.payload.to_string()}")
            obj = codec.decode(bytes(reply.ok.payload.to_bytes()), f"{op} reply")
            self.intent_rtt_ms.append((time.perf_counter() - t0) * 1e3)
            if obj.get("ok"):
                return obj.get("value")
            raise ValueError(str(obj.get("error", "refused")))
        raise ValueError(f"{op}: no reply from onboard {self.name!r} within {timeout:g} s")

    def _send(self, op: str, *args: Any, urgent: bool = False, **kwargs: Any) -> Future:
        return (self._urgent if urgent else self._pool).submit(self._query, op, *args, **kwargs)

    def launch(self) -> Future:
        return self._send("launch")

    def abort(self, reason: str = "operator abort") -> Future:
        """Sent at once on a thread of its own (never behind another intent)."""
        return self._send("abort", reason, urgent=True)

    def vehicle_action(self, name: str, *args: float) -> Future:
        safety = name in ("land", "hold", "return_to_launch", "kill", "disarm")
        return self._send("vehicle_action", name, *[float(a) for a in args], urgent=safety)

    def set_goal_spec(self, mode: str, offset_m: np.ndarray, yaw: float) -> Future:
        offset = np.asarray(offset_m, dtype=float)
        if offset.shape != (3,) or not np.all(np.isfinite(offset)) or not np.isfinite(yaw):
            raise ValueError(f"goal offset: expected 3 finite numbers, got {offset_m}")
        return self._send("set_goal_spec", mode, offset.tolist(), float(yaw))

    def set_reference_from_picked(self, lines_px: list[np.ndarray]) -> Future:
        picked = np.array(lines_px, dtype=float).reshape(-1, 2)
        if len(picked) < 3:
            raise ValueError(f"pick at least 3 lines, got {len(picked)}")
        return self._send("set_reference_from_picked", picked.tolist())

    def set_guidance(self, **values: Any) -> Future:
        dataclasses.replace(self.guidance, **values)  # ConfigError naming the key, here
        fut = self._send("set_guidance", **{k: float(v) for k, v in values.items()})

        def applied(f: Future) -> None:
            if f.exception() is None and isinstance(f.result(), dict):
                self.guidance = dataclasses.replace(self.guidance, **f.result())

        fut.add_done_callback(applied)
        return fut

    def choose_pattern(self, name: str) -> Future:
        return self._send("choose_pattern", name)

    def start_recording(self, path: str) -> Future:
        """Record onboard, where every event is (the path is on the vehicle's computer)."""
        return self._send("start_recording", path)

    def stop_recording(self, *, wait: bool = False) -> Future:
        return self._send("stop_recording")

    def set_view(self, mode: str, value: int) -> Future:
        return self._send("view", mode, int(value))

    def detect_candidates(self, n_events: int | None = None) -> np.ndarray:
        try:
            w = self._query("detect_candidates", timeout=3.0)
            found = codec.array_from_wire(w, "candidates")
        except ValueError as exc:
            self.log.add("warning", f"line candidates: {exc}")
            found = None
        if found is None:
            _, snap = self.latest.get()
            return snap.candidates_px if snap is not None else np.zeros((0, 2))
        return found.reshape(-1, 2)

    def recent_events(self) -> np.ndarray:
        _, snap = self.latest.get()
        return snap.recent_events if snap is not None else np.zeros(0, EVENT_DTYPE)


def _guarded(rt: RemoteRuntime, what: str, fn):
    """A subscriber callback that hands ``fn`` the payload and logs, never raises, a bad one."""
    bad = collections.Counter()

    def cb(sample) -> None:
        try:
            payload = bytes(sample.payload.to_bytes())
            rt.bytes_received[what] += len(payload)
            fn(payload)
        except codec.LinkError as exc:
            bad[what] += 1
            if bad[what] in (1, 10, 100) or bad[what] % 1000 == 0:
                rt.log.add("error", f"onboard {rt.name!r}: {exc} (refused; {bad[what]} so far)")

    return cb
