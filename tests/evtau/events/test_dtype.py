import numpy as np

from evtau.events.dtype import EVENT_DTYPE, copy_events, copy_events_into, make_events


def _events(n, seed=0):
    rng = np.random.default_rng(seed)
    return make_events(
        np.arange(n) * 3, rng.integers(0, 346, n), rng.integers(0, 260, n), rng.choice([-1, 1], n)
    )


def test_copies_of_events_are_equal_and_independent_whatever_their_layout():
    ev = _events(1000)
    for src in (ev, ev[::3], ev[10:20], ev[:0]):  # contiguous, strided, a slice, empty
        got = copy_events(src)
        assert got.dtype == EVENT_DTYPE and np.array_equal(got, src)
        if len(got):
            got["x"][0] += 1
            assert not np.array_equal(got, src)  # a copy, not a view
    # another layout with the same fields (a reader's wider record) is converted by field
    wide = np.zeros(5, [("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "i1"), ("z", "f8")])
    wide["t"], wide["x"], wide["p"] = np.arange(5), 7, 1
    got = copy_events(wide[["t", "x", "y", "p"]])
    assert got.dtype == EVENT_DTYPE and list(got["t"]) == list(range(5)) and set(got["x"]) == {7}


def test_copy_into_a_slice_fills_only_that_slice():
    dst = _events(100, seed=1)
    before = dst.copy()
    src = _events(30, seed=2)
    copy_events_into(dst[40:70], src)
    assert np.array_equal(dst[40:70], src)
    assert np.array_equal(dst[:40], before[:40]) and np.array_equal(dst[70:], before[70:])
    copy_events_into(dst[:10], src[::3])  # a strided source: field by field
    assert np.array_equal(dst[:10], src[::3])
