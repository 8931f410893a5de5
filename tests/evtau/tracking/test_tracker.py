"""The whole tracker: accuracy, θ wrap, loss and re-acquisition, malformed input."""

import math

import numpy as np
import pytest
from conftest import events_on_line

from evtau.config import load_config
from evtau.events.dtype import make_events
from evtau.geometry.lines import closest_representation
from evtau.tracking.detector import detect_lines
from evtau.tracking.params import LossConfig as Loss
from evtau.tracking.params import PatternConfig as Pattern
from evtau.tracking.params import TrackerConfig
from evtau.tracking.synthetic import MovingSegments, line_error_px, square_pattern
from evtau.tracking.tracker import LineTracker


def _run(scene, events, cfg=None, packet_us=1000):
    tr = LineTracker(cfg or TrackerConfig(), scene.camera, scene.lines_at(0))
    t = events["t"]
    idx = np.searchsorted(t, np.arange(0, int(t[-1]) + packet_us + 1, packet_us))
    outs = [tr.process(events[a:b]) for a, b in zip(idx[:-1], idx[1:], strict=True)]
    return tr, [o for o in outs if o.t_us >= 0]


def test_tracks_moving_lines_within_one_pixel():
    scene = MovingSegments(square_pattern(), omega_rad_s=0.4, amplitude_px=(20.0, 12.0))
    ev = scene.events(0.6, rate_per_line_hz=150_000, noise_rate_hz=50_000, seed=1)
    tr, outs = _run(scene, ev)
    err = np.array(
        [line_error_px(o.lines_px, scene.segments_at(o.t_us), scene.camera) for o in outs]
    )
    assert err.mean() < 1.0, err.mean(axis=0)
    assert np.percentile(err, 99) < 2.5
    assert all(h.tracked for h in tr.health())
    assert sum(o.n_updates for o in outs) > 50  # the event frames did contribute
    # the scene moved far more than the error: the tracker followed it
    moved = line_error_px(scene.lines_at(0), scene.segments_at(outs[-1].t_us), scene.camera)
    assert moved.min() > 5.0


def test_line_rotating_through_theta_zero_is_tracked_without_jump():
    # a vertical line (θ = 0 ≡ π) off the centre, rotating through vertical at t = 0.3 s
    seg = np.array([[[40.0, -90.0], [40.0, 90.0]]])
    c, s = math.cos(-0.3), math.sin(-0.3)
    seg = seg @ np.array([[c, -s], [s, c]]).T
    scene = MovingSegments(seg, omega_rad_s=1.0, amplitude_px=(0.0, 0.0))
    ev = scene.events(0.6, rate_per_line_hz=150_000, noise_rate_hz=10_000, seed=2)
    _, outs = _run(scene, ev)
    thetas = np.array([o.lines_px[0, 0] for o in outs])
    assert thetas.min() < 0.2 and thetas.max() > math.pi - 0.2  # canonical θ did wrap
    err = np.array([line_error_px(o.lines_px, scene.segments_at(o.t_us))[0] for o in outs])
    assert err.max() < 2.0
    steps = [
        np.abs(closest_representation(b.lines_px[0], a.lines_px[0]) - a.lines_px[0])
        for a, b in zip(outs[:-1], outs[1:], strict=True)
    ]
    steps = np.array(steps)
    assert steps[:, 0].max() < 0.05 and steps[:, 1].max() < 2.0  # no jump (a flip: ≈ π, 2ρ)


def test_lost_line_is_reported_and_reacquired(rng, camera):
    cfg = TrackerConfig(loss=Loss(lost_age_ms=20.0), frame_events=400)
    lines = [[math.pi / 2, -40.0], [0.0, 30.0]]
    tr = LineTracker(cfg, camera, lines)
    t = 0
    for _ in range(20):  # both lines visible
        ev = np.sort(
            np.concatenate([events_on_line(rng, camera, *l, 200, t0=t, dt=5) for l in lines]),
            order="t",
        )
        out = tr.process(ev)
        t += 1000
    assert out.tracked.all()
    for _ in range(40):  # line 0 disappears (occluded) for 40 ms
        out = tr.process(events_on_line(rng, camera, 0.0, 30.0, 200, t0=t, dt=5))
        t += 1000
    assert not out.tracked[0] and out.tracked[1]
    h = tr.health()[0]
    assert h.lost_count == 1 and h.age_us > 20_000 and h.lifetime < 1.0
    for _ in range(40):  # it comes back 3 px away: re-acquired by an event frame
        ev = np.sort(
            np.concatenate(
                [
                    events_on_line(rng, camera, math.pi / 2, -37.0, 200, t0=t, dt=5),
                    events_on_line(rng, camera, 0.0, 30.0, 200, t0=t, dt=5),
                ]
            ),
            order="t",
        )
        out = tr.process(ev)
        t += 1000
    assert out.tracked.all()
    assert abs(out.lines_px[0, 1] - (-37.0)) < 0.7


def test_empty_packet_returns_current_estimate(camera):
    tr = LineTracker(TrackerConfig(), camera, [[0.5, 10.0]])
    out = tr.process(make_events([], [], [], []))
    assert out.n_estimates == 0 and out.t_us == -1
    assert np.allclose(out.lines_px, [[0.5, 10.0]])


def test_malformed_input_is_refused_with_a_clear_error(camera):
    tr = LineTracker(TrackerConfig(), camera, [[0.5, 10.0]])
    with pytest.raises(ValueError, match="non-decreasing"):
        tr.process(make_events([5, 3, 7], [1, 2, 3], [1, 2, 3], 1))
    with pytest.raises(ValueError, match="outside the 346×260 sensor"):
        tr.process(make_events([1, 2], [10, 400], [5, 5], 1))
    with pytest.raises(TypeError, match="EVENT_DTYPE"):
        tr.process(np.zeros(3))
    tr.process(make_events([100, 200], [1, 2], [1, 2], 1))
    with pytest.raises(ValueError, match="run backwards"):
        tr.process(make_events([150], [1], [1], 1))
    assert tr.process(make_events([300], [1], [1], 1)).t_us == 300  # still works afterwards
    for bad in ([[np.nan, 1.0]], [[0.1, np.inf]], np.zeros((0, 2)), np.zeros((2, 3))):
        with pytest.raises(ValueError, match="initial_lines_px"):
            LineTracker(TrackerConfig(), camera, bad)
        with pytest.raises(ValueError, match="initial_lines_px"):
            tr.reset(bad)


def test_read_only_and_strided_packets_use_the_one_compiled_kernel(camera):
    """Packets from a read-only buffer (np.frombuffer: the simulated camera's chunks, a file)
    and single events are tracked by the kernel compiled for the usual packet, not a new
    specialisation: numba compiles again for each new array layout or a read-only array, and a
    one-event read-only packet compiled the whole tracker mid-flight (a 14 s stall on PX4 SITL)."""
    from evtau.tracking.packet import check_packet, process_packet

    tr = LineTracker(TrackerConfig(), camera, [[0.5, 10.0]])
    tr.process(make_events([100, 200], [1, 2], [1, 2], 1))  # the usual packet: compiled
    kernels = (process_packet, check_packet)
    before = [len(k.signatures) for k in kernels]
    raw = make_events([300, 400, 500], [3, 4, 5], [3, 4, 5], 1).tobytes()
    ev = np.frombuffer(raw, dtype=make_events([], [], [], []).dtype)
    assert not ev.flags.writeable
    for packet in (ev[:1], ev[1:2], ev[2:]):  # one-event views: contiguous and read-only
        assert tr.process(packet).t_us == int(packet["t"][-1])
    assert [len(k.signatures) for k in kernels] == before


def test_reset_and_outputs_are_canonical(camera):
    tr = LineTracker(TrackerConfig(), camera, [[math.pi + 0.2, 5.0]])
    assert np.allclose(tr.lines_px, [[0.2, -5.0]])
    tr.reset([[0.1, 1.0], [1.0, 2.0]])
    assert tr.n_lines == 2 and tr.covariances.shape == (2, 2, 2)
    assert np.all(np.linalg.eigvalsh(tr.covariances) > 0)


def test_detector_proposes_the_pattern_lines():
    scene = MovingSegments(square_pattern(), omega_rad_s=0.0, amplitude_px=(0.0, 0.0))
    ev = scene.events(0.02, rate_per_line_hz=100_000, noise_rate_hz=50_000, seed=3)[-2000:]
    lines, votes = detect_lines(ev, scene.camera, max_lines=4)
    assert len(lines) == 4 and np.all(np.diff(votes) <= 0)
    truth = scene.lines_at(0)
    for l in truth:
        d = np.abs(closest_representation(lines, l) - l)
        assert np.min(d[:, 0] * 100 + d[:, 1]) < 1.5


def test_from_config():
    cfg = load_config()
    tr = LineTracker.from_config(cfg, [[0.0, 0.0]])
    assert tr.config == cfg.tracker


_SQUARE_MOTION = dict(omega_rad_s=0.3, amplitude_px=(15.0, 10.0), frequency_hz=0.5)


def _square_missing_a_side(duration_s, gone_us, back_us, *extra):
    """A turning, shifting square whose side 3 shows no events in [gone_us, back_us), plus
    ``extra`` event arrays: (scene, time-ordered events)."""
    square = square_pattern(60.0)
    scene = MovingSegments(square, **_SQUARE_MOTION)
    three = MovingSegments(square[:3], **_SQUARE_MOTION).events(duration_s, seed=1)
    side = MovingSegments(square[3:], **_SQUARE_MOTION)
    side = side.events(duration_s, noise_rate_hz=0.0, seed=2)
    side = side[(side["t"] < gone_us) | (side["t"] >= back_us)]
    events = np.sort(np.concatenate([three, side, *extra]), order="t")
    return scene, events


def _run_1ms(cfg, scene, events, end_us):
    """Track ``events`` in 1 ms packets: (output, per-line error px) after each."""
    tr = LineTracker(cfg, scene.camera, scene.lines_at(0))
    idx = np.searchsorted(events["t"], np.arange(0, end_us + 1, 1000))
    for a, b in zip(idx[:-1], idx[1:], strict=True):
        out = tr.process(events[a:b])
        yield out, line_error_px(out.lines_px, scene.segments_at(out.t_us), scene.camera)


def test_lost_line_rides_with_its_pattern_and_is_reacquired_where_it_reappears():
    # the square turns 12° and shifts ~15 px while one side is occluded for 0.7 s: the lost side
    # is held where the three others put it, so it is found again as soon as it reappears
    scene, events = _square_missing_a_side(1.4, 300_000, 1_000_000)
    held, back = [], None
    for out, err in _run_1ms(TrackerConfig(), scene, events, 1_400_000):
        if 600_000 <= out.t_us < 1_000_000:
            assert not out.tracked[3]
            held.append(err[3])
        if out.t_us >= 1_000_000 and back is None and out.tracked[3]:
            back = out.t_us
    assert max(held) < 2.0, max(held)  # the side moved by ~10 px meanwhile
    assert back is not None and back - 1_000_000 < 50_000, back
    assert out.tracked.all() and err.max() < 1.0, err


def _false_tracked_ms_with_a_decoy(cfg):
    # one side of the square vanishes at 0.3 s and a parallel decoy (a ball's rim, a strand)
    # shows 7 px beside it for 0.25 s; the side is back at 0.6 s
    decoy = MovingSegments(square_pattern(60.0)[3:], center_px=(-7.0, 0.0), **_SQUARE_MOTION)
    decoy_ev = decoy.events(0.25, noise_rate_hz=0.0, seed=3, t0_us=300_000)
    scene, events = _square_missing_a_side(1.0, 300_000, 600_000, decoy_ev)
    bad = 0
    for out, err in _run_1ms(cfg, scene, events, 1_000_000):
        bad += int(out.tracked[3] and err[3] > 3.0)
    return bad, out, err


def test_lost_line_is_not_reacquired_on_clutter_beside_where_its_pattern_puts_it():
    bad, out, err = _false_tracked_ms_with_a_decoy(TrackerConfig())
    assert bad <= 150, bad
    assert out.tracked.all() and err.max() < 1.0, err
    # re-acquired within the innovation gate alone, it follows the decoy twice as long
    assert (
        _false_tracked_ms_with_a_decoy(TrackerConfig(pattern=Pattern(pattern_gate_px=0.0)))[0]
        >= 2 * bad
    )


def _decoy_while_side_is_sparse(cfg):
    # a slowly moving square; for 0.2 s its side 3 shows a tenth of its events (an edge buried
    # in a net's strands) and a parallel decoy 7 px beside it (a strand, a ball's rim) dominates
    # the side's frame window: every event frame then misses the side (the decoy is outside its
    # association gate, the side's own cluster under half the window's peak), while its events
    # still feed Algorithm 1
    motion = dict(omega_rad_s=0.02, amplitude_px=(2.0, 1.5), frequency_hz=0.5)
    square = square_pattern(60.0)
    scene = MovingSegments(square, **motion)
    three = MovingSegments(square[:3], **motion).events(0.8, seed=1)
    side_m = MovingSegments(square[3:], **motion)
    side = side_m.events(0.8, noise_rate_hz=0.0, seed=2)
    side = side[(side["t"] < 300_000) | (side["t"] >= 500_000)]
    sparse = side_m.events(0.2, 10_000.0, noise_rate_hz=0.0, seed=4, t0_us=300_000)
    decoy = MovingSegments(square[3:], center_px=(-7.0, 0.0), **motion)
    decoy_ev = decoy.events(0.2, noise_rate_hz=0.0, seed=3, t0_us=300_000)
    events = np.sort(np.concatenate([three, side, sparse, decoy_ev]), order="t")
    lost_ms, worst = 0, 0.0
    for out, err in _run_1ms(cfg, scene, events, 800_000):
        if 300_000 <= out.t_us < 500_000:
            lost_ms += int(not out.tracked[3])
            worst = max(worst, float(err[3]))
    return lost_ms, worst, out, err


def test_a_line_the_frames_miss_stays_tracked_while_its_pattern_holds_it():
    lost_ms, worst, out, err = _decoy_while_side_is_sparse(TrackerConfig())
    assert lost_ms == 0 and worst < 2.0, (lost_ms, worst)
    assert out.tracked.all() and err.max() < 1.5, err
    # without the pattern's word the missed frames make it lost, and it is re-acquired on the decoy
    lost_ms, worst, *_ = _decoy_while_side_is_sparse(
        TrackerConfig(pattern=Pattern(pattern_gate_px=0.0))
    )
    assert lost_ms > 0 and worst > 5.0, (lost_ms, worst)
