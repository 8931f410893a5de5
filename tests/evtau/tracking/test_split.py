import numpy as np
import pytest

from evtau.events.dtype import make_events
from evtau.tracking.split import DROPPED, TO_EVENT, TO_FRAME, EventSplitter, split_events


def test_split_rates_and_disjoint():
    n = 200_000
    ev = make_events(np.arange(n), np.arange(n) % 300, np.arange(n) % 200, 1)
    a, b = split_events(ev, 0.6, 0.3, seed=3)
    assert abs(len(a) / n - 0.6) < 0.01
    assert abs(len(b) / n - 0.3) < 0.01
    assert len(np.intersect1d(a["t"], b["t"])) == 0  # t is unique here: disjoint streams
    assert np.all(np.diff(a["t"]) > 0) and np.all(np.diff(b["t"]) > 0)  # order kept


def test_split_is_seeded_and_packet_size_invariant():
    whole = EventSplitter(0.6, 0.4, seed=7).labels(10_000)
    s = EventSplitter(0.6, 0.4, seed=7)
    parts = np.concatenate([s.labels(1), s.labels(999), s.labels(9000)])
    assert np.array_equal(whole, parts)
    other = EventSplitter(0.6, 0.4, seed=8).labels(10_000)
    assert not np.array_equal(whole, other)
    assert set(np.unique(whole)) <= {TO_EVENT, TO_FRAME}
    assert DROPPED not in whole  # γe + γi = 1 drops nothing


@pytest.mark.parametrize("ge, gi", [(0.7, 0.4), (-0.1, 0.5), (0.5, 1.2)])
def test_split_rejects_bad_shares(ge, gi):
    with pytest.raises(ValueError, match="gamma"):
        EventSplitter(ge, gi)
