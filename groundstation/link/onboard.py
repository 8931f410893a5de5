"""The onboard end of the link: publishes what the loop does, serves the operator's intents.

It sits beside the control loop, never in it. A thread of its own reads the runtime's newest
snapshot (30 Hz) and publishes what is new (codec.py); intents arrive as Zenoh queries and go to
the runtime's intent methods, which the loop executes between packets, and the reply says whether
they were accepted. The loop never waits for the ground: a maneuver in progress completes or
aborts by its own checks whether or not anyone watches.

The operator token is checked here, on the vehicle, for every intent that commands: a ground
(or any peer that reaches the endpoint) without it can watch, not command.

A ground heard and then silent for ``limits.ground_link_timeout_s`` is a lost ground link: an idle vehicle in
the air holds, a maneuver in progress continues (``limits.ground_link_lost = "continue"``) or
aborts, and the state says so to any ground that comes back.
"""

from __future__ import annotations

import collections
import dataclasses
import hmac
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from typing import Any

import numpy as np

from groundstation.dashboard.overlay import display_table, event_keys
from groundstation.link import codec
from groundstation.link.session import check_name, key, undeclare_all
from groundstation.runtime import is_live
from groundstation.snapshots import Snapshot

__all__ = ["OnboardLink", "station_info"]

COMMANDS = {
    "launch",
    "abort",
    "vehicle_action",
    "set_goal_spec",
    "set_reference_from_picked",
    "set_guidance",
    "choose_pattern",
    "start_recording",
    "stop_recording",
}
"""Intents that command (the token is required); the others only read or set the view."""

READS = {"detect_candidates", "view"}

REPLY_WAIT_S = 8.0
"""How long an intent's reply waits for its outcome (a vehicle action's, e.g. takeoff)."""


class OnboardLink:
    """Publish ``runtime``'s snapshots under ``evtau/<name>/…`` and serve its intents."""

    def __init__(
        self,
        runtime,
        session,
        name: str,
        *,
        token: str | None = None,
        info: dict[str, Any] | None = None,
        choose_pattern: Callable[[str], Future] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.runtime = runtime
        self.session = session
        self.name = check_name(name)
        self.token = token
        self.choose_pattern = choose_pattern
        self.info = dict(info or {})
        self.clock = clock
        limits = runtime.config.limits
        self.ground_timeout_s = limits.ground_link_timeout_s
        self.ground_lost_action = limits.ground_link_lost
        self.view = ("count", 2000)
        self._display_table = display_table(runtime.camera)
        self.last_ground: float | None = None
        """``clock()`` of the ground's newest heartbeat (None: no ground seen yet)."""
        self.ground_lost = False
        self.paused = False
        """Publish nothing (the intents are still served): bench link's "without" phase."""
        self.publish_s = 0.0
        """Seconds spent encoding and publishing, in all (the link's cost to the onboard CPU)."""
        self.published = 0
        self.bytes_sent = collections.Counter()
        self.intent_delay_ms: collections.deque[float] = collections.deque(maxlen=1000)
        """Send-to-arrival delay of each intent, ms (the sender's wall clock: one computer)."""
        self._stop = threading.Event()
        self._pool = ThreadPoolExecutor(2, thread_name_prefix="evtau-intent")
        self._gap_last_t = -np.inf
        self._trail_last: np.ndarray | None = None
        self._messages_sent = 0
        self._guidance: tuple[Any, dict[str, Any]] = (None, {})
        self._threads = [
            threading.Thread(target=self._publish_loop, name="evtau-link-pub", daemon=True),
            threading.Thread(target=self._watch_ground, name="evtau-link-ground", daemon=True),
        ]
        self._decl: list[Any] = []

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        s, n = self.session, self.name
        self._pubs = {
            w: s.declare_publisher(key(n, w))
            for w in ("state", "lines", "gaps", "image", "messages")
        }
        self._decl += list(self._pubs.values())
        self._decl.append(s.declare_queryable(key(n, "intent"), self._on_intent))
        self._decl.append(s.declare_queryable(key(n, "info"), self._on_info))
        self._decl.append(s.declare_subscriber(key(n, "ground"), self._on_ground))
        self._decl.append(s.liveliness().declare_token(key(n, "alive")))
        for t in self._threads:
            t.start()

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            if t.is_alive():
                t.join(2.0)
        undeclare_all(self._decl)
        self._pool.shutdown(wait=False, cancel_futures=True)

    # ------------------------------------------------------------------ publishing
    def _publish_loop(self) -> None:
        seq = -1
        while not self._stop.is_set():
            seq, snap = self.runtime.latest.wait_newer(seq, timeout=0.5)
            if snap is None or self._stop.is_set() or self.paused:
                continue
            t0 = time.perf_counter()
            try:
                self.publish(snap)
            except Exception as exc:  # noqa: BLE001 - the link must not stop on one bad snapshot
                self.runtime.log.add("error", f"link: publishing snapshot {snap.seq}: {exc!r}")
            self.publish_s += time.perf_counter() - t0

    def _put(self, what: str, obj: dict[str, Any]) -> None:
        payload = codec.encode(obj)
        self.bytes_sent[what] += len(payload)
        self._pubs[what].put(payload)

    def publish(self, snap: Snapshot) -> None:
        """Publish one snapshot: image, lines, new gaps, new messages, then the state."""
        cam = self.runtime.camera
        mode, value = self.view
        # the image goes out undistorted, as the ground draws the lines (remote.py)
        keys = event_keys(
            snap.recent_events, cam.width, cam.height, mode, value, self._display_table
        )
        image = codec.image_from_keys(keys, (cam.height, cam.width))
        self._put("image", {"seq": snap.seq, "counts": image})
        self._put(
            "lines",
            {
                "seq": snap.seq,
                **codec.wire_from_lines(snap.lines, snap.goal_lines_px, snap.candidates_px),
            },
        )
        self._publish_gaps(snap)
        fresh = min(snap.messages_total - self._messages_sent, len(snap.messages))
        if fresh > 0:
            self._put(
                "messages",
                {
                    "seq": snap.seq,
                    "total": snap.messages_total,
                    "new": list(snap.messages[-fresh:]),
                },
            )
        self._messages_sent = snap.messages_total
        trail = snap.trail
        start, trail_reset = 0, True
        if self._trail_last is not None and len(trail):
            hits = np.nonzero(np.all(trail == self._trail_last, axis=1))[0]
            if len(hits):
                start, trail_reset = int(hits[-1]) + 1, False
        if len(trail):
            self._trail_last = trail[-1].copy()
        rec = self.runtime.recorder
        ground_age = (
            self.clock() - self.last_ground if self.last_ground is not None else float("inf")
        )
        self._put(
            "state",
            {
                "seq": snap.seq,
                "t": snap.t,
                "wall": time.time(),
                "vehicle": codec.wire_from_state(snap.vehicle),
                "maneuver": [
                    snap.maneuver_state,
                    snap.maneuver_reason,
                    snap.t_maneuver,
                    snap.main_gap,
                ],
                "checks": codec.wire_from_checks(snap.checks),
                "command": np.asarray(snap.command, float).tolist(),
                "rates": codec.wire_from_rates(snap.rates),
                "goal_pose": codec.wire_from_array(snap.goal_pose),
                "trail": codec.wire_from_array(trail[start:], "<f4"),
                "trail_reset": trail_reset,
                "velocity_bias": np.asarray(snap.velocity_bias, float).tolist(),
                "tilt_bias_deg": np.asarray(snap.tilt_bias_deg, float).tolist(),
                "guidance": self._guidance_dict(),
                "recorder": rec.status if rec is not None else None,
                "ground": {"ok": not self.ground_lost, "age_s": ground_age},
                "messages_total": snap.messages_total,
            },
        )
        self.published += 1

    def _guidance_dict(self) -> dict[str, Any]:
        """The guidance values, converted once per change (the loop replaces the object)."""
        g = self.runtime.guidance
        if self._guidance[0] is not g:
            self._guidance = (g, dataclasses.asdict(g))
        return self._guidance[1]

    def _publish_gaps(self, snap: Snapshot) -> None:
        """The gap samples newer than those sent (a new maneuver's restart its clock: a reset),
        at most one each ``GAP_SAMPLE_S`` and always the newest."""
        hist = snap.gap_history
        reset = (not hist and self._gap_last_t > -np.inf) or (
            bool(hist) and hist[-1].t < self._gap_last_t
        )
        last = -np.inf if reset else self._gap_last_t
        new = []
        for s in reversed(hist):
            if s.t <= last:
                break
            new.append(s)
        kept: list = []
        for s in reversed(new):
            since = kept[-1].t if kept else last
            if s.t >= since + codec.GAP_SAMPLE_S or s is new[0]:
                kept.append(s)
        if kept or reset:
            self._gap_last_t = kept[-1].t if kept else -np.inf
            self._put("gaps", {"seq": snap.seq, **codec.wire_from_gaps(kept, reset)})

    # ------------------------------------------------------------------ queries
    def _on_info(self, query) -> None:
        cfg = dataclasses.asdict(self.runtime.config)
        query.reply(
            query.key_expr,
            codec.encode(
                {"name": self.name, "config": cfg, "token": self.token is not None, **self.info}
            ),
        )

    def _on_ground(self, sample) -> None:
        self.last_ground = self.clock()

    def _on_intent(self, query) -> None:
        received = time.time()
        try:
            req = codec.decode(bytes(query.payload.to_bytes()) if query.payload else b"", "intent")
            op = req.get("op")
            if op not in COMMANDS | READS:
                raise codec.LinkError(f"intent: unknown op {op!r}")
            if op in COMMANDS and not self._token_ok(req.get("token")):
                raise PermissionError(
                    f"refused onboard {self.name!r}: wrong or missing operator token"
                )
            sent = req.get("sent")
            if isinstance(sent, float):
                self.intent_delay_ms.append((received - sent) * 1e3)
            args, kwargs = list(req.get("args") or []), dict(req.get("kwargs") or {})
        except (codec.LinkError, PermissionError) as exc:
            self._reply(query, {"ok": False, "error": str(exc)})
            if isinstance(exc, PermissionError):
                self.runtime.log.add("warning", str(exc) + f" ({req.get('op')})")
            return
        if op == "abort":
            # at once, on this thread (the commander never waits: commander.py); Hold's outcome
            # is awaited on the pool, not here, where it would hold up the session's callbacks
            try:
                fut = self.runtime.abort(*args, **kwargs)
            except Exception as exc:  # noqa: BLE001 - every refusal goes back to the operator
                self._reply(query, {"ok": False, "error": str(exc)})
                return
            self._pool.submit(self._answer, query, op, lambda: fut, [], {}, received)
            return
        self._pool.submit(self._answer, query, op, self._method(op), args, kwargs, received)

    def _token_ok(self, given: Any) -> bool:
        if self.token is None:
            return True
        return isinstance(given, str) and hmac.compare_digest(given, self.token)

    def _method(self, op: str) -> Callable[..., Any]:
        if op == "choose_pattern":
            if self.choose_pattern is None:
                raise ValueError("this vehicle has no pattern scene: pick lines on the image")
            return self.choose_pattern
        if op == "view":
            return self._set_view
        if op == "detect_candidates":
            return lambda: codec.wire_from_array(self.runtime.detect_candidates())
        fn = getattr(self.runtime, op)
        if op == "set_goal_spec":
            return lambda mode, offset, yaw: fn(mode, np.asarray(offset, float), float(yaw))
        if op == "set_reference_from_picked":
            return lambda lines: fn([np.asarray(v, float) for v in lines])
        if op == "set_guidance":
            return lambda **v: _then(fn(**v), dataclasses.asdict)
        return fn

    def _set_view(self, mode: str, value: int) -> None:
        if mode not in ("count", "time") or not isinstance(value, int) or not 1 <= value <= 30000:
            raise ValueError(f"view: expected count or time and 1–30000, got {mode!r}, {value!r}")
        self.view = (mode, value)

    def _answer(self, query, op, fn, args, kwargs, received: float) -> None:
        try:
            result = fn(*args, **kwargs)
            # a Future (the loop executes it), and a vehicle action's own Future inside it
            for _ in range(2):
                if not isinstance(result, Future):
                    break
                result = result.result(REPLY_WAIT_S)
            if isinstance(result, np.ndarray):
                result = result.tolist()
            reply = {"ok": True, "value": result if _plain(result) else None}
        except FutureTimeout:
            reply = {"ok": False, "error": f"{op}: no outcome onboard within {REPLY_WAIT_S:g} s"}
        except Exception as exc:  # noqa: BLE001 - every refusal goes back to the operator
            reply = {"ok": False, "error": str(exc) or type(exc).__name__}
        reply["onboard_ms"] = (time.time() - received) * 1e3
        self._reply(query, reply)

    @staticmethod
    def _reply(query, obj: dict[str, Any]) -> None:
        try:
            query.reply(query.key_expr, codec.encode(obj))
        except Exception:  # noqa: BLE001 - the asker is gone (timed out): nothing to tell
            pass

    # ------------------------------------------------------------------ ground link
    def _watch_ground(self) -> None:
        # a link that was never up is not lost: until a ground is heard, nothing happens (the
        # vehicle may be flown by hand while the operator's laptop connects)
        while not self._stop.wait(0.1):
            if self.last_ground is None:
                continue
            silent = self.clock() - self.last_ground
            lost = silent > self.ground_timeout_s
            if lost and not self.ground_lost:
                self.ground_lost = True
                self._on_ground_lost(silent)
            elif not lost and self.ground_lost:
                self.ground_lost = False
                self.runtime.log.add("info", "ground link back")

    def _on_ground_lost(self, silent: float) -> None:
        rt = self.runtime
        what = f"ground link lost (no ground for {silent:.1f} s)"
        if rt.maneuver.commanding:
            if self.ground_lost_action == "abort":
                rt.abort(f"{what}: aborting (limits.ground_link_lost = abort)")
            else:
                rt.log.add("warning", f"{what}: the maneuver continues on its own checks")
            return
        if rt.vehicle.state().in_air:
            rt.log.add("warning", f"{what}: holding")
            rt.vehicle_action("hold")
        else:
            rt.log.add("warning", f"{what}: on the ground, nothing to do")


def station_info(runtime, patterns: list[str], world: dict[str, Any], vehicle: str) -> dict:
    """What a ground asks once (``evtau/<name>/info``), besides the configuration: the camera,
    the pattern names (the scene's first), the scene's segments and colours, the vehicle."""
    cam = runtime.camera
    return {
        "camera": {
            "width": cam.width,
            "height": cam.height,
            "fx": cam.fx,
            "fy": cam.fy,
            "cx": cam.cx,
            "cy": cam.cy,
            "distortion": list(cam.distortion),
        },
        "patterns": list(patterns),
        "world": {
            "segments": codec.wire_from_array(world["segments"]),
            "colors": codec.wire_from_array(world["colors"], "|u1"),
        },
        "vehicle": vehicle,
        "live": is_live(runtime.source),
    }


def _then(fut: Future, fn: Callable[[Any], Any]) -> Future:
    out: Future = Future()

    def done(f: Future) -> None:
        if (exc := f.exception()) is not None:
            out.set_exception(exc)
        else:
            out.set_result(fn(f.result()))

    fut.add_done_callback(done)
    return out


def _plain(value: Any) -> bool:
    """Whether msgpack can carry ``value`` as it is."""
    return value is None or isinstance(value, bool | int | float | str | list | dict | tuple)
