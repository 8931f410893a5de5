"""Random split of the event stream into two disjoint streams (paper Section III, after [22]).

Each event is drawn once: with probability γe it goes to the event-by-event tracker
(:data:`TO_EVENT`), with probability γi to the event-frame tracker (:data:`TO_FRAME`), otherwise it
is dropped (:data:`DROPPED`, only when γe + γi < 1). The two estimators therefore never share an
event, which keeps the EKF's prediction and observation noises independent. The generator is a
seeded SplitMix64 whose state carries over from packet to packet, so a stream split in packets of
any size gives the same labels as the whole stream at once.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["DROPPED", "TO_EVENT", "TO_FRAME", "EventSplitter", "split_events"]

TO_EVENT = 1
TO_FRAME = 2
DROPPED = 0


@njit(cache=True, nogil=True)
def _split_labels(n, state, gamma_e, gamma_i, out):
    """Fill ``out[:n]`` with stream labels; ``state`` (uint64[1]) is the SplitMix64 counter."""
    # thresholds on the top 53 bits of each draw
    scale = 9007199254740992.0  # 2**53
    th_e = gamma_e * scale
    th_i = (gamma_e + gamma_i) * scale
    s = state[0]
    for i in range(n):
        s += np.uint64(0x9E3779B97F4A7C15)
        z = s
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
        r = float(z >> np.uint64(11))
        if r < th_e:
            out[i] = 1
        elif r < th_i:
            out[i] = 2
        else:
            out[i] = 0
    state[0] = s


class EventSplitter:
    """Seeded, stateful splitter: :meth:`labels` gives one label per event, in stream order."""

    def __init__(self, gamma_e: float, gamma_i: float, seed: int = 0) -> None:
        if not (
            0.0 <= gamma_e <= 1.0 and 0.0 <= gamma_i <= 1.0 and gamma_e + gamma_i <= 1.0 + 1e-12
        ):
            raise ValueError(
                f"expected 0 ≤ gamma_e, gamma_i and gamma_e + gamma_i ≤ 1, got {gamma_e}, {gamma_i}"
            )
        if seed < 0:
            raise ValueError(f"seed: expected ≥ 0, got {seed}")
        self.gamma_e = float(gamma_e)
        self.gamma_i = float(gamma_i)
        self._state = np.array([(seed * 0x9E3779B97F4A7C15) % 2**64], dtype=np.uint64)

    def labels(self, n: int) -> np.ndarray:
        """Labels (n,) uint8 of the next ``n`` events: TO_EVENT, TO_FRAME or DROPPED."""
        out = np.empty(n, dtype=np.uint8)
        if n:
            _split_labels(n, self._state, self.gamma_e, self.gamma_i, out)
        return out


def split_events(
    events: np.ndarray, gamma_e: float = 0.6, gamma_i: float = 0.4, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Split a packet into (event-by-event stream, event-frame stream), disjoint, order kept."""
    labels = EventSplitter(gamma_e, gamma_i, seed).labels(len(events))
    return events[labels == TO_EVENT], events[labels == TO_FRAME]
