"""Onboard and ground apart (groundstation/link): the loop with its OnboardLink on one Zenoh
session, the ground's RemoteRuntime on another, over loopback TCP with scouting off.

The onboard side is the real station: the simulated vehicle, the real tracker, paced to the wall
clock. Everything the ground knows it learned over the link.
"""

from __future__ import annotations

import time
import zlib

import numpy as np
import pytest
from waiting import free_port, wait_for

from evtau.config import load_config
from evtau.events.dtype import EVENT_DTYPE
from groundstation.app import build_station, pattern_scene, track_pattern
from groundstation.dashboard.overlay import event_counts, event_keys
from groundstation.link import codec
from groundstation.link.onboard import OnboardLink, station_info
from groundstation.link.remote import RemoteRuntime
from groundstation.link.session import check_endpoint, key, open_session
from groundstation.vehicles.base import VehicleState

TOKEN = "onboard-secret"


class Onboard:
    """The onboard program's parts (groundstation/onboard.py run_onboard), in this process."""

    def __init__(self, overrides=(), token=TOKEN):
        # Tg = 4 s: as the browser tests, a maneuver the default vehicle flies unsaturated
        cfg = load_config(overrides=["guidance.Tg_s=4.0", "guidance.line_hold_s=0", *overrides])
        self.runtime, source = build_station(cfg)
        choose, names, world = pattern_scene(self.runtime, source)
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.session = open_session(listen=[self.endpoint])
        self.link = OnboardLink(
            self.runtime,
            self.session,
            "t1",
            token=token,
            info=station_info(self.runtime, names, world, "simulated"),
            choose_pattern=choose,
        )
        self.runtime.warm_up()
        self.runtime.start()
        track_pattern(self.runtime, choose, names[0], live=False)
        self.link.start()

    def log_text(self) -> str:
        _, snap = self.runtime.latest.get()
        return "\n".join(snap.messages) if snap is not None else ""

    def close(self):
        self.link.stop()
        self.runtime.stop()
        self.session.close()


class Ground:
    def __init__(self, onboard: Onboard, token=TOKEN):
        self.session = open_session(connect=[onboard.endpoint])
        self.rt = RemoteRuntime(self.session, "t1", token=token)
        self.rt.start()
        wait_for(lambda: self.rt.latest.get()[1], what="the first snapshot over the link")
        wait_for(lambda: onboard.link.last_ground is not None, what="the onboard to hear it")

    def snap(self):
        return self.rt.latest.get()[1]

    def close(self):
        self.rt.stop()
        self.session.close()


@pytest.fixture
def onboard(request):
    ob = Onboard(getattr(request, "param", ()))
    yield ob
    ob.close()


def set_goal_ready(ground: Ground):
    ground.rt.set_goal_spec("above pattern", np.array([0.0, 0.0, -1.0]), 0.0).result(15)
    wait_for(lambda: ground.snap().maneuver_state == "ready", what="ready, seen on the ground")


def launch(ground: Ground, attempts: int = 3):
    """Launch as an operator does: a check can fail between "ready" and the press (a line the
    hover leaves silent for a moment); the refusal names it, and the operator presses again."""
    for _ in range(attempts):
        wait_for(lambda: ground.snap().maneuver_state == "ready", what="ready, seen on the ground")
        try:
            return ground.rt.launch().result(15)
        except ValueError as exc:
            if "failing checks" not in str(exc):
                raise
            last = exc
    raise AssertionError(f"not launched in {attempts} presses: {last}")


# ---------------------------------------------------------------------------- messages
def test_the_event_image_crosses_the_link_exactly_as_the_view_draws_it():
    rng = np.random.default_rng(0)
    ev = np.zeros(3000, EVENT_DTYPE)
    ev["t"] = np.arange(3000)
    ev["x"], ev["y"] = rng.integers(0, 346, 3000), rng.integers(0, 260, 3000)
    ev["x"][:40], ev["y"][:40] = 7, 9  # one pixel past the saturation
    ev["p"] = rng.choice([-1, 1], 3000)
    counts = event_counts(ev, 346, 260, "count", 3000)
    # what the link sends, made from the events alone: the view's counts, saturated; also in
    # the "time" mode
    image = codec.image_from_keys(event_keys(ev, 346, 260, "count", 3000), (260, 346))
    back = codec.counts_from_image(image, (260, 346))
    assert np.array_equal(back, np.minimum(counts, 3))
    for mode, value in (("count", 500), ("time", 1)):
        c = event_counts(ev, 346, 260, mode, value)
        got = codec.image_from_keys(event_keys(ev, 346, 260, mode, value), (260, 346))
        assert np.array_equal(codec.counts_from_image(got, (260, 346)), np.minimum(c, 3))
    empty = codec.image_from_keys(np.zeros(0, np.int64), (260, 346))
    assert not codec.counts_from_image(empty, (260, 346)).any()
    # the ground's events give back the same image (it draws and picks on them)
    again = event_counts(codec.events_from_counts(back, 5, EVENT_DTYPE), 346, 260, "count", 30000)
    assert np.array_equal(again, back)
    assert len(image) < 12_000  # 3000 events: a few kB, not the 180 kB of raw counts
    # README: ~1.2 kB a frame of 2000 events on the pattern's lines (36 kB/s at 30 fps in bench
    # link); here 2000 events on four strokes, half a pixel of scatter
    k = rng.integers(0, 4, 2000)
    s = rng.random(2000)
    lines = np.zeros(2000, EVENT_DTYPE)
    lines["x"] = np.clip(40 + 260 * s + rng.normal(0, 0.5, 2000), 0, 345)
    lines["y"] = np.clip(30 + 60 * k + 20 * s * (k % 2) + rng.normal(0, 0.5, 2000), 0, 259)
    lines["p"] = rng.choice([-1, 1], 2000)
    frame = codec.image_from_keys(event_keys(lines, 346, 260, "count", 2000), (260, 346))
    assert len(frame) < 2_500, len(frame)


def test_a_bad_message_is_refused_saying_which_and_where():
    with pytest.raises(codec.LinkError, match="state: not a msgpack message"):
        codec.decode(b"\xc1garbage", "state")
    with pytest.raises(codec.LinkError, match=r"image: not a zlib-compressed event image"):
        codec.counts_from_image(b"\x89PNG but not", (260, 346))
    with pytest.raises(codec.LinkError, match=r"image: expected the counts as bytes, got NoneType"):
        codec.counts_from_image(None, (260, 346))  # a message without its counts
    # an image that points outside the sensor, repeats a pixel, or would unpack without end
    far = np.array([(2 * 260 * 346 + 1) << 2 | 1], "<u4")
    with pytest.raises(codec.LinkError, match=r"outside the 260×346 image"):
        codec.counts_from_image(zlib.compress(far.tobytes()), (260, 346))
    with pytest.raises(codec.LinkError, match=r"a pixel repeated"):
        codec.counts_from_image(zlib.compress(np.array([5, 1], "<u4").tobytes()), (260, 346))
    bomb = zlib.compress(b"\x05\x00\x00\x00" * (2 * 260 * 346 + 1), 9)
    with pytest.raises(codec.LinkError, match=r"more pixels than the image has"):
        codec.counts_from_image(bomb, (260, 346))
    with pytest.raises(codec.LinkError, match=r"cut short"):
        codec.counts_from_image(zlib.compress(np.arange(1, 9, dtype="<u4"))[:-3], (260, 346))
    with pytest.raises(codec.LinkError, match=r"state.vehicle.armed"):
        codec.state_from_wire({"armed": "maybe", "position_ned_m": [0, 0]})
    v = VehicleState(position_ned_m=np.array([1.0, 2.0, -3.0]), yaw=0.5, armed=True)
    w = codec.decode(codec.encode({"v": codec.wire_from_state(v)}), "state")["v"]
    back = codec.state_from_wire(w)
    assert np.array_equal(back.position_ned_m, v.position_ned_m) and back.armed and back.yaw == 0.5


def test_an_endpoint_is_checked_naming_the_flag():
    assert check_endpoint("tcp/192.168.1.20:7447", "--remote")
    with pytest.raises(ValueError, match="--listen '192.168.1.20:7447': expected a Zenoh"):
        check_endpoint("192.168.1.20:7447", "--listen")


# ---------------------------------------------------------------------------- flights
def test_a_maneuver_launched_from_the_ground_flies_onboard_to_done_with_its_gaps_on_the_ground(
    onboard,
):
    ground = Ground(onboard)
    stranger = Ground(onboard, token="not-the-token")
    try:
        set_goal_ready(ground)
        # a ground without the token watches but cannot command: refused on the vehicle
        with pytest.raises(ValueError, match="refused onboard 't1': wrong or missing operator"):
            stranger.rt.launch().result(15)
        assert onboard.runtime.maneuver.state.value == "ready"
        assert stranger.snap().maneuver_state == "ready"
        launch(ground)
        wait_for(
            lambda: ground.snap().maneuver_state in ("done", "aborted"),
            timeout=120,
            what="the maneuver to end, seen on the ground",
        )
        snap = ground.snap()
        assert snap.maneuver_state == "done", snap.maneuver_reason
        ours, theirs = snap.gap_history, onboard.runtime.latest.get()[1].gap_history
        tg = onboard.runtime.guidance.Tg_s
        # plotted live: from the launch to past Tg, at the link's 10 ms resolution
        assert ours[0].t < 0.05 and ours[-1].t > tg
        assert len(ours) > 0.8 * ours[-1].t / codec.GAP_SAMPLE_S
        # the same samples as onboard (float32 on the wire)
        for s in ours[:: max(1, len(ours) // 20)]:
            match = min(theirs, key=lambda o, s=s: abs(o.t - s.t))
            assert abs(match.t - s.t) < 1e-5
            np.testing.assert_allclose(s.gaps, match.gaps, atol=1e-6)
        # the gaps closed (seen on the ground): the main one to under a fifth of its start
        g0 = abs(ours[0].gaps[snap.main_gap])
        assert abs(ours[-1].gaps[snap.main_gap]) < 0.2 * g0
        wait_for(
            lambda: any("maneuver done" in m for m in ground.snap().messages),
            what="the message, on the ground",
        )
    finally:
        stranger.close()
        ground.close()


@pytest.mark.parametrize(
    "onboard", [("limits.ground_link_timeout_s=0.5",)], indirect=True, ids=["timeout 0.5 s"]
)
def test_the_maneuver_finishes_onboard_when_the_ground_goes_mid_flight(onboard):
    ground = Ground(onboard)
    set_goal_ready(ground)
    launch(ground)
    wait_for(lambda: onboard.runtime.maneuver.state.value == "running", what="running")
    ground.close()  # the dashboard's computer goes away mid-maneuver
    wait_for(
        lambda: onboard.runtime.maneuver.state.value in ("done", "aborted"),
        timeout=120,
        what="the maneuver to end onboard",
    )
    assert onboard.runtime.maneuver.state.value == "done", onboard.runtime.maneuver.reason
    wait_for(lambda: "maneuver done" in onboard.log_text(), what="the snapshot of done")
    assert "ground link lost" in onboard.log_text()
    assert "the maneuver continues on its own checks" in onboard.log_text()


@pytest.mark.parametrize(
    "onboard", [("limits.ground_link_timeout_s=0.5",)], indirect=True, ids=["timeout 0.5 s"]
)
def test_an_idle_vehicle_in_the_air_holds_when_the_ground_goes(onboard, monkeypatch):
    holds = []
    vehicle = onboard.runtime.vehicle
    real_hold = vehicle.hold
    monkeypatch.setattr(vehicle, "hold", lambda: holds.append(time.monotonic()) or real_hold())
    assert onboard.link.last_ground is None  # no ground yet: nothing is lost
    ground = Ground(onboard)
    wait_for(lambda: onboard.link.last_ground is not None, what="the ground's heartbeat")
    time.sleep(1.0)  # twice the timeout with the ground there: no loss
    if holds or onboard.link.ground_lost:
        ground.close()
        raise AssertionError(f"held with the ground there: {onboard.log_text()}")
    gone = time.monotonic()
    ground.close()
    wait_for(lambda: holds, timeout=10, what="Hold sent to the vehicle")
    assert 0.4 < holds[0] - gone < 1.5
    wait_for(lambda: "ground link lost (no ground for" in onboard.log_text(), what="said")
    assert "): holding" in onboard.log_text()
    # a ground that comes back is told: the state carries the link's word
    back = Ground(onboard)
    try:
        wait_for(lambda: not onboard.link.ground_lost, what="the link back")
        wait_for(lambda: any("ground link back" in m for m in back.snap().messages), what="told")
    finally:
        back.close()


def test_abort_from_the_ground_stops_the_maneuver_onboard_at_once(onboard):
    ground = Ground(onboard)
    try:
        set_goal_ready(ground)
        launch(ground)
        wait_for(lambda: onboard.runtime.maneuver.state.value == "running", what="running")
        t0 = time.monotonic()
        ground.rt.abort("operator abort (ground)")
        wait_for(lambda: onboard.runtime.maneuver.state.value == "aborted", timeout=5, what="abort")
        took = time.monotonic() - t0
        assert took < 0.5, f"the abort took {took * 1e3:.0f} ms to reach the maneuver"
        assert np.all(onboard.runtime.command == 0)
        assert max(onboard.link.intent_delay_ms) < 50
        wait_for(lambda: ground.snap().maneuver_state == "aborted", what="seen on the ground")
    finally:
        ground.close()


def test_a_malformed_intent_is_refused_and_the_link_goes_on(onboard):
    ground = Ground(onboard)
    try:
        replies = list(
            ground.session.get(key("t1", "intent"), payload=b"\xc1\x00not msgpack", timeout=5)
        )
        obj = codec.decode(bytes(replies[0].ok.payload.to_bytes()), "reply")
        assert not obj["ok"] and "intent: not a msgpack message" in obj["error"]
        with pytest.raises(ValueError, match="unknown op 'fly_away'"):
            ground.rt._query("fly_away")
        seq = ground.rt.latest.get()[0]
        wait_for(lambda: ground.rt.latest.get()[0] > seq + 5, what="snapshots after them")
        assert len(ground.rt.detect_candidates()) >= 3  # and intents are still answered
    finally:
        ground.close()


def test_the_ground_sees_the_onboard_side_go_within_a_second():
    ob = Onboard()
    ground = Ground(ob)
    try:
        assert ground.snap().onboard_link == ""
        gone = time.monotonic()
        ob.close()
        wait_for(lambda: ground.snap().onboard_link, timeout=5, what="the loss shown")
        assert time.monotonic() - gone < 1.0
        assert not ground.snap().vehicle.link_ok
    finally:
        ground.close()
