"""The DVS pixel model: log-intensity memory, ON/OFF thresholds, refractory period and noise.

Per pixel (as in ESIM and v2e, see :mod:`evtau.sim.params` for the values and their sources):

- a memorised log intensity ``M``; between two renders the log intensity ``L`` is interpolated
  linearly, and every time ``L − M`` reaches ``+θ_on`` (``−θ_off``) an ON (OFF) event is emitted at
  the interpolated time (µs) and ``M`` moves by the threshold;
- thresholds differ per pixel: ``θ ~ N(θ_nominal, σ)`` (mismatch), fixed for the sensor's life;
- after an event the pixel is blind for the refractory period; a crossing inside it fires when the
  period ends if ``L − M`` is still beyond the threshold (the memory only moves with an event);
- leak: ``M`` drifts down by ``leak_rate · θ_on`` per second, so a static pixel emits ON events at
  ``leak_rate`` (v2e's leak model), with a random initial phase per pixel;
- shot noise: Poisson events of random polarity at ``shot_noise_rate_hz`` per pixel, independent
  of the memory (a readout error; v2e also resets the memory, which doubles its effective rate);
- hot pixels: a few pixels fire at ``hot_pixel_rate_hz``.

The pixel state is O(pixels); events leave in packets, so memory stays bounded for any flight.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from evtau.events.dtype import EVENT_DTYPE
from evtau.sim.params import EventCameraConfig, LightingConfig

__all__ = ["EventCamera"]

_MAX_PER_PIXEL = 64


@njit(cache=True, nogil=True, error_model="numpy")
def _events_from_change(
    L0,
    L1,
    mem,
    thr_on,
    thr_off,
    t_last,
    leak_dt,
    t0_us,
    t1_us,
    refr_us,
    out_t,
    out_x,
    out_y,
    out_p,
    count,
    start,
    width,
):  # pragma: no cover - numba
    """Threshold crossings of the linear interpolation L0 → L1 over [t0_us, t1_us].

    Arrays are flat (H·W). Writes events from ``count`` on; returns (count, next_pixel): when the
    output is full it stops before a pixel (leaving it untouched) so the caller can grow the
    buffers and resume from ``next_pixel``.
    """
    n = L0.shape[0]
    cap = out_t.shape[0]
    span = t1_us - t0_us
    loc_t = np.empty(_MAX_PER_PIXEL, np.int64)
    loc_p = np.empty(_MAX_PER_PIXEL, np.int8)
    for i in range(start, n):
        th_on = thr_on[i]
        th_off = thr_off[i]
        m = mem[i]
        lk = leak_dt * th_on
        D0 = L0[i] - m
        D1 = L1[i] - m + lk
        if D0 < th_on and D0 > -th_off and D1 < th_on and D1 > -th_off:
            mem[i] = m - lk
            continue
        f = 0.0
        tl = t_last[i]
        k = 0
        while k < _MAX_PER_PIXEL:
            Df = D0 + (D1 - D0) * f
            if Df >= th_on:
                fc = f
                pol = 1
            elif Df <= -th_off:
                fc = f
                pol = 0
            elif D1 >= th_on:
                fc = f + (th_on - Df) / (D1 - Df) * (1.0 - f)
                pol = 1
            elif D1 <= -th_off:
                fc = f + (-th_off - Df) / (D1 - Df) * (1.0 - f)
                pol = 0
            else:
                break
            tc = t0_us + fc * span
            te = tc if tc > tl + refr_us else tl + refr_us
            if te > t1_us:
                break  # still refractory at the end of the interval: fires later
            fe = (te - t0_us) / span
            De = D0 + (D1 - D0) * fe
            if (pol == 1 and De < th_on - 1e-6) or (pol == 0 and De > -th_off + 1e-6):
                f = fe  # the crossing was undone during the refractory period
                continue
            loc_t[k] = np.int64(te + 0.5)
            loc_p[k] = pol
            k += 1
            tl = te
            if pol == 1:
                m += th_on
                D0 -= th_on
                D1 -= th_on
            else:
                m -= th_off
                D0 += th_off
                D1 += th_off
            f = fe
        if count + k > cap:
            return count, i
        for j in range(k):
            out_t[count] = loc_t[j]
            out_x[count] = i % width
            out_y[count] = i // width
            out_p[count] = loc_p[j]
            count += 1
        mem[i] = m - lk
        t_last[i] = tl
    return count, n


class EventCamera:
    """Pixel state of a DVS of ``width × height``; turns log images into events.

    Call :meth:`reset` with the first log image, then :meth:`integrate` with each new render.
    """

    def __init__(
        self,
        width: int,
        height: int,
        cfg: EventCameraConfig,
        light: LightingConfig,
        rng: np.random.Generator,
    ) -> None:
        self.width, self.height = width, height
        self.cfg, self.light = cfg, light
        self.rng = rng
        n = width * height
        self.thr_on = np.maximum(
            rng.normal(cfg.threshold_on, cfg.threshold_sigma, n), cfg.threshold_min
        ).astype(np.float32)
        self.thr_off = np.maximum(
            rng.normal(cfg.threshold_off, cfg.threshold_sigma, n), cfg.threshold_min
        ).astype(np.float32)
        self.hot = rng.choice(n, size=min(cfg.hot_pixels, n), replace=False)
        self._phase = rng.uniform(0.0, 1.0, n).astype(np.float32)
        self.mem = np.zeros(n, np.float32)
        self.t_last = np.full(n, -1e18)
        self.L = np.zeros(n, np.float32)
        self._cap = 1 << 16
        self._alloc(self._cap)

    def _alloc(self, cap: int) -> None:
        self._t = np.empty(cap, np.int64)
        self._x = np.empty(cap, np.uint16)
        self._y = np.empty(cap, np.uint16)
        self._p = np.empty(cap, np.int8)

    @property
    def noise_rate_hz(self) -> float:
        """Expected background events per second of the whole sensor (leak + shot + hot)."""
        n = self.width * self.height
        return (
            n * (self.light.leak_rate_hz + self.light.shot_noise_rate_hz)
            + len(self.hot) * self.cfg.hot_pixel_rate_hz
        )

    def reset(self, L: np.ndarray) -> None:
        """Start from log image L (H, W): memory set with a random leak phase per pixel."""
        flat = np.ascontiguousarray(L, dtype=np.float32).ravel()
        self.L[:] = flat
        # memory below L by a random fraction of θ_on: leak events start uniformly in phase
        self.mem[:] = flat - self._phase * self.thr_on if self.light.leak_rate_hz > 0 else flat
        self.t_last[:] = -1e18

    def integrate(self, L_new: np.ndarray, t0_us: int, t1_us: int) -> np.ndarray:
        """Events (EVENT_DTYPE, unsorted) between the previous image (at t0) and L_new (at t1)."""
        if t1_us <= t0_us:
            raise ValueError(f"integrate: expected t1_us > t0_us, got {t1_us} ≤ {t0_us}")
        flat = np.ascontiguousarray(L_new, dtype=np.float32).ravel()
        leak_dt = self.light.leak_rate_hz * (t1_us - t0_us) * 1e-6
        refr_us = self.cfg.refractory_s * 1e6
        count, start = 0, 0
        n = flat.shape[0]
        while True:
            count, start = _events_from_change(
                self.L,
                flat,
                self.mem,
                self.thr_on,
                self.thr_off,
                self.t_last,
                leak_dt,
                float(t0_us),
                float(t1_us),
                refr_us,
                self._t,
                self._x,
                self._y,
                self._p,
                count,
                start,
                self.width,
            )
            if start >= n:
                break
            self._cap *= 2
            old = (self._t[:count], self._x[:count], self._y[:count], self._p[:count])
            self._alloc(self._cap)
            self._t[:count], self._x[:count], self._y[:count], self._p[:count] = old
        self.L[:] = flat
        noise = self._noise(t0_us, t1_us)
        ev = np.empty(count + len(noise), EVENT_DTYPE)
        ev["t"][:count] = self._t[:count]
        ev["x"][:count] = self._x[:count]
        ev["y"][:count] = self._y[:count]
        ev["p"][:count] = self._p[:count]
        ev[count:] = noise
        return ev

    def _noise(self, t0_us: int, t1_us: int) -> np.ndarray:
        """Shot noise over all pixels and hot-pixel events in (t0, t1] (Poisson)."""
        rng = self.rng
        dt = (t1_us - t0_us) * 1e-6
        n_pix = self.width * self.height
        k_shot = rng.poisson(self.light.shot_noise_rate_hz * n_pix * dt)
        k_hot = rng.poisson(self.cfg.hot_pixel_rate_hz * dt, len(self.hot))
        k = k_shot + int(k_hot.sum())
        ev = np.empty(k, EVENT_DTYPE)
        if k == 0:
            return ev
        pix = np.concatenate([rng.integers(0, n_pix, k_shot), np.repeat(self.hot, k_hot)])
        ev["t"] = rng.integers(t0_us + 1, t1_us + 1, k)
        ev["x"] = pix % self.width
        ev["y"] = pix // self.width
        ev["p"] = rng.integers(0, 2, k)
        return ev
