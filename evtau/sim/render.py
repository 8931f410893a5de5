"""Anti-aliased rendering of a pattern's log radiance from a camera pose (numba kernels).

The image is the log of the linear radiance each pixel integrates (the DVS works on log intensity):

- background: the ray of every pixel meets the textured plane; the plane's log reflectance is a
  periodic band-limited texture sampled bilinearly (rays that miss it see the sky);
- strokes: every segment is drawn as a tube of diameter ``width_m`` (seen from above the same as
  a painted stripe; at oblique views a painted stripe would foreshorten, ignored). Coverage is
  analytic: the exact 1-D box-filter overlap of a pixel with the stroke's cross-section at the
  pixel's distance from the projected segment, the half-width ``f·(w/2)/z`` taken from the
  perspective-correct inverse depth along the segment. Strokes composite in linear radiance
  (``(1 − α) I + α I_stroke``, what the pixel integrates), bottom to top.

Only pixels within reach of a stroke are visited (a scanline over the stroke's band), so the cost
is one pass over the image for the background plus the area of the strokes.

Lens distortion: with a camera that has it (``camera.distortion``), every sensor pixel looks
along the ray of its undistorted position (the camera's undistortion table). The background is
traced ray by ray at those positions. The strokes are drawn through the pinhole model on a canvas
in undistorted pixels that covers the whole sensor's view (for the example DAVIS346 calibration,
454 × 339 for the 346 × 260 sensor) as their coverage α and premultiplied linear radiance; each
sensor pixel takes both, bilinearly, at its undistorted position (the "over" operator is linear
in them, so resampling keeps the composite what a pixel integrates) and lays them over its
background. Straight edges come out bent as a real lens bends them. The footprint of a sensor
pixel on the canvas is taken as one canvas pixel (a barrel lens's outer pixels see slightly
more: their edges are rendered a little too sharp).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numba import njit

from evtau.geometry.camera import Camera
from evtau.geometry.undistort import undistort_map
from evtau.sim.patterns import BackgroundSpec, Pattern

__all__ = ["Renderer", "make_texture", "project_segments_px"]

_NEAR_M = 0.02


def make_texture(bg: BackgroundSpec) -> np.ndarray:
    """Periodic log-reflectance texture (n, n) float32: Gaussian-filtered white noise of σ given.

    n is the power of two at or above texture_tile_m / texel_m (the texel shrinks to fit the tile).

    Filtering in the Fourier domain makes the tile seamless (it repeats every texture_tile_m).
    """
    n = 1 << max(3, int(math.ceil(math.log2(bg.texture_tile_m / bg.texel_m))))
    if bg.texture_sigma == 0.0:
        return np.zeros((n, n), np.float32)
    rng = np.random.default_rng(bg.seed)
    noise = rng.standard_normal((n, n))
    k = np.fft.fftfreq(n, d=bg.texture_tile_m / n)
    kx, ky = np.meshgrid(k, k, indexing="ij")
    # Gaussian of standard deviation texture_scale_m in space
    filt = np.exp(-2.0 * (np.pi * bg.texture_scale_m) ** 2 * (kx * kx + ky * ky))
    tex = np.real(np.fft.ifft2(np.fft.fft2(noise) * filt))
    tex *= bg.texture_sigma / max(float(tex.std()), 1e-12)
    return tex.astype(np.float32)


@njit(cache=True, nogil=True, inline="always")
def _ground(tex, mask, s, pa, pb, A0, B0, k, log_base, log_sky):  # pragma: no cover - numba
    """Log radiance where the ray with parameter ``s`` meets the plane (bilinear texture)."""
    if s <= 0.0:
        return log_sky
    a = (A0 + s * pa) * k
    b = (B0 + s * pb) * k
    fa0 = math.floor(a)
    fb0 = math.floor(b)
    fa = a - fa0
    fb = b - fb0
    ia = int(fa0) & mask
    ib = int(fb0) & mask
    ja = (ia + 1) & mask
    jb = (ib + 1) & mask
    t = (1.0 - fa) * ((1.0 - fb) * tex[ia, ib] + fb * tex[ia, jb]) + fa * (
        (1.0 - fb) * tex[ja, ib] + fb * tex[ja, jb]
    )
    return log_base + t


@njit(cache=True, nogil=True, fastmath=True, error_model="numpy")
def _render_background_through(L, tex, params, uv):  # pragma: no cover - numba
    """As :func:`_render_background`, each pixel's ray through its undistorted position
    (``uv`` (H, W, 2): the lens's table, in the params' pinhole pixels)."""
    H, W = L.shape
    mask = tex.shape[0] - 1
    num, n0, nu, nv = params[0], params[1], params[2], params[3]
    A0, a0, au, av = params[4], params[5], params[6], params[7]
    B0, b0, bu, bv = params[8], params[9], params[10], params[11]
    log_base, log_sky, k = params[12], params[13], params[14]
    for v in range(H):
        for u in range(W):
            uu = uv[v, u, 0]
            vv = uv[v, u, 1]
            den = n0 + nu * uu + nv * vv
            s = num / den if den != 0.0 else -1.0
            pa = a0 + au * uu + av * vv
            pb = b0 + bu * uu + bv * vv
            L[v, u] = _ground(tex, mask, s, pa, pb, A0, B0, k, log_base, log_sky)


@njit(cache=True, nogil=True, fastmath=True, error_model="numpy")
def _render_background(L, tex, params):  # pragma: no cover - numba
    """L[v, u] = log radiance of the background plane (or sky) for every pixel.

    params: num, n0, nu, nv, A0, a0, au, av, B0, b0, bu, bv, log_base, log_sky, inv_texel
    (ray parameter s = num / (n0 + nu u + nv v); texture coordinates A0 + s (a0 + au u + av v),
    likewise B; see Renderer._background_params). ``tex`` is (n, n) with n a power of two.
    """
    H, W = L.shape
    mask = tex.shape[0] - 1
    num, n0, nu, nv = params[0], params[1], params[2], params[3]
    A0, a0, au, av = params[4], params[5], params[6], params[7]
    B0, b0, bu, bv = params[8], params[9], params[10], params[11]
    log_base, log_sky, k = params[12], params[13], params[14]
    for v in range(H):
        den = n0 + nv * v
        pa = a0 + av * v
        pb = b0 + bv * v
        for u in range(W):
            s = num / den if den != 0.0 else -1.0
            L[v, u] = _ground(tex, mask, s, pa, pb, A0, B0, k, log_base, log_sky)
            den += nu
            pa += au
            pb += bu


@njit(cache=True, nogil=True, inline="always")
def _cover_pixel(
    L, C, premult, u, v, u0, v0, dx, dy, inv_len2, iz0, diz, hw_scale, log_s, lin_s
):  # pragma: no cover
    """Composite the stroke over pixel (u, v): into log radiance ``L``, or (``premult``) into
    the coverage ``L`` and premultiplied linear radiance ``C`` of the strokes alone (the "over"
    operator, which bilinear resampling preserves)."""
    t = ((u - u0) * dx + (v - v0) * dy) * inv_len2
    if t < 0.0:
        t = 0.0
    elif t > 1.0:
        t = 1.0
    ex = u - (u0 + t * dx)
    ey = v - (v0 + t * dy)
    d = math.sqrt(ex * ex + ey * ey)
    hw = hw_scale * (iz0 + t * diz)
    # 1-D box filter: overlap of [d − ½, d + ½] with [−hw, hw]
    hi = hw if hw < d + 0.5 else d + 0.5
    lo = -hw if -hw > d - 0.5 else d - 0.5
    alpha = hi - lo
    if alpha <= 0.0:
        return
    if alpha > 1.0:
        alpha = 1.0
    if premult:
        C[v, u] = (1.0 - alpha) * C[v, u] + alpha * lin_s
        L[v, u] = L[v, u] + alpha * (1.0 - L[v, u])
    elif alpha >= 1.0:
        L[v, u] = log_s
    else:
        L[v, u] = math.log((1.0 - alpha) * math.exp(L[v, u]) + alpha * lin_s)


@njit(cache=True, nogil=True)
def _draw_strokes(L, C, premult, strokes):  # pragma: no cover - numba
    """Composite strokes over L (or, ``premult``, into coverage L and premultiplied radiance C,
    see :func:`_cover_pixel`). strokes (K, 8): u0, v0, u1, v1, iz0, iz1, hw_scale, log_radiance.

    ``hw_scale`` = f · width/2: the half-width in pixels is hw_scale · (1/z) along the segment.
    """
    H, W = L.shape
    for k in range(strokes.shape[0]):
        u0, v0, u1, v1 = strokes[k, 0], strokes[k, 1], strokes[k, 2], strokes[k, 3]
        iz0, iz1, hws, log_s = strokes[k, 4], strokes[k, 5], strokes[k, 6], strokes[k, 7]
        lin_s = math.exp(log_s)
        reach = hws * (iz0 if iz0 > iz1 else iz1) + 1.0
        umin = max(int(math.floor(min(u0, u1) - reach)), 0)
        umax = min(int(math.ceil(max(u0, u1) + reach)), W - 1)
        vmin = max(int(math.floor(min(v0, v1) - reach)), 0)
        vmax = min(int(math.ceil(max(v0, v1) + reach)), H - 1)
        if umin > umax or vmin > vmax:
            continue
        dx = u1 - u0
        dy = v1 - v0
        len2 = dx * dx + dy * dy
        diz = iz1 - iz0
        if len2 < 1e-12:
            for v in range(vmin, vmax + 1):
                for u in range(umin, umax + 1):
                    _cover_pixel(
                        L, C, premult, u, v, u0, v0, 0.0, 0.0, 0.0, iz0, 0.0, hws, log_s, lin_s
                    )
            continue
        inv_len2 = 1.0 / len2
        length = math.sqrt(len2)
        if abs(dx) >= abs(dy):
            # mostly horizontal: per column, the rows within reach of the line
            half = reach * length / abs(dx)
            slope = dy / dx
            for u in range(umin, umax + 1):
                vc = v0 + (u - u0) * slope
                lo = max(int(math.floor(vc - half)), vmin)
                hi = min(int(math.ceil(vc + half)), vmax)
                for v in range(lo, hi + 1):
                    _cover_pixel(
                        L, C, premult, u, v, u0, v0, dx, dy, inv_len2, iz0, diz, hws, log_s, lin_s
                    )
        else:
            half = reach * length / abs(dy)
            slope = dx / dy
            for v in range(vmin, vmax + 1):
                uc = u0 + (v - v0) * slope
                lo = max(int(math.floor(uc - half)), umin)
                hi = min(int(math.ceil(uc + half)), umax)
                for u in range(lo, hi + 1):
                    _cover_pixel(
                        L, C, premult, u, v, u0, v0, dx, dy, inv_len2, iz0, diz, hws, log_s, lin_s
                    )


@njit(cache=True, nogil=True, fastmath=True, error_model="numpy")
def _composite(L, A, C):  # pragma: no cover - numba
    """L ← log((1 − A) e^L + C): the strokes (coverage A, premultiplied radiance C) over the
    background, at the pixels they cover."""
    H, W = L.shape
    for v in range(H):
        for u in range(W):
            a = A[v, u]
            if a > 0.0:
                L[v, u] = math.log((1.0 - a) * math.exp(L[v, u]) + C[v, u])


def project_segments_px(
    segments_m: np.ndarray, camera: Camera, T_world_cam: np.ndarray, near: float = _NEAR_M
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pinhole projection of world segments (N, 2, 3), clipped to z ≥ ``near``.

    Returns pixel endpoints (N, 2, 2), inverse depths (N, 2) and a mask (N,) of visible segments.
    """
    R_wc, t_wc = T_world_cam[:3, :3], T_world_cam[:3, 3]
    p = (segments_m - t_wc) @ R_wc  # camera frame, (N, 2, 3)
    z = p[..., 2]
    visible = (z[:, 0] > near) | (z[:, 1] > near)
    a, b = p[:, 0], p[:, 1]
    for end, other in ((a, b), (b, a)):
        behind = (end[:, 2] < near) & visible
        if np.any(behind):
            s = (near - end[behind, 2]) / (other[behind, 2] - end[behind, 2])
            end[behind] = end[behind] + s[:, None] * (other[behind] - end[behind])
    z = np.where(visible[:, None], p[..., 2], 1.0)
    uv = np.empty(p.shape[:2] + (2,))
    uv[..., 0] = camera.fx * p[..., 0] / z + camera.cx
    uv[..., 1] = camera.fy * p[..., 1] / z + camera.cy
    return uv, 1.0 / z, visible


class Renderer:
    """Renders a :class:`Pattern` to log radiance images (H, W) float32 for a camera pose."""

    def __init__(
        self, pattern: Pattern, camera: Camera, *, illuminance: float, contrast_scale: float
    ):
        self.pattern = pattern
        self.camera = camera
        self._lens_maps: tuple[np.ndarray, np.ndarray] | None = None
        self._pinhole = camera
        if camera.has_distortion:
            lens = undistort_map(camera)
            u0, v0, u1, v1 = lens.bounds_px
            ox, oy = math.ceil(-u0) + 2, math.ceil(-v0) + 2
            self._pinhole = Camera(
                math.ceil(u1) + ox + 3,
                math.ceil(v1) + oy + 3,
                camera.fx,
                camera.fy,
                camera.cx + ox,
                camera.cy + oy,
            )
            self._lens_uv = np.ascontiguousarray(lens.exact + np.float32([ox, oy]))
            self._lens_maps = (
                np.ascontiguousarray(lens.exact[..., 0] + np.float32(ox)),
                np.ascontiguousarray(lens.exact[..., 1] + np.float32(oy)),
            )
            # the strokes' coverage and premultiplied radiance on the canvas, and on the sensor
            shape = (self._pinhole.height, self._pinhole.width)
            self._canvas = (np.zeros(shape, np.float32), np.zeros(shape, np.float32))
        self._no_canvas = np.zeros((1, 1), np.float32)
        bg = pattern.background
        self.texture = make_texture(bg)
        if contrast_scale != 1.0:
            self.texture *= np.float32(contrast_scale)
        self.inv_texel = self.texture.shape[0] / bg.texture_tile_m
        n = np.asarray(bg.normal, dtype=float)
        self.normal = n / np.linalg.norm(n)
        # texture axes e1, e2 ⟂ normal
        helper = np.array([0.0, 0.0, 1.0]) if abs(self.normal[2]) < 0.9 else np.array([1.0, 0, 0])
        e1 = np.cross(helper, self.normal)
        self.e1 = e1 / np.linalg.norm(e1)
        self.e2 = np.cross(self.normal, self.e1)
        self.p0 = np.asarray(bg.point_m, dtype=float)
        self.log_base = math.log(illuminance * bg.reflectance)
        self.log_sky = math.log(illuminance * bg.sky)
        self.contrast_scale = contrast_scale
        self.static_log_radiance = self.log_base + contrast_scale * pattern.contrasts
        self.object_log_radiance = self.log_base + contrast_scale * pattern.object_contrasts
        f = 0.5 * (camera.fx + camera.fy)
        self.static_hw_scale = f * 0.5 * pattern.widths_m
        self.object_hw_scale = f * 0.5 * pattern.object_widths_m

    def _background_params(self, T_world_cam: np.ndarray) -> np.ndarray:
        cam = self._pinhole
        R, C = T_world_cam[:3, :3], T_world_cam[:3, 3]
        # ray direction in world for pixel (u, v): d = c0 + u cu + v cv
        cu = R[:, 0] / cam.fx
        cv = R[:, 1] / cam.fy
        c0 = R[:, 2] - cam.cx * cu - cam.cy * cv
        n = self.normal
        num = float(n @ (self.p0 - C))
        rel = C - self.p0
        return np.array(
            [
                num,
                n @ c0,
                n @ cu,
                n @ cv,
                rel @ self.e1,
                c0 @ self.e1,
                cu @ self.e1,
                cv @ self.e1,
                rel @ self.e2,
                c0 @ self.e2,
                cu @ self.e2,
                cv @ self.e2,
                self.log_base,
                self.log_sky,
                self.inv_texel,
            ],
            dtype=np.float64,
        )

    def strokes(self, T_world_cam: np.ndarray, t_s: float) -> np.ndarray:
        """The (K, 8) stroke table of the visible static segments and objects at ``t_s``
        (pixels of the pinhole canvas: the sensor's own without distortion)."""
        p = self.pattern
        segs, hws, logs = p.segments_m, self.static_hw_scale, self.static_log_radiance
        if len(p.objects_m):
            segs = np.concatenate([segs, p.object_segments_at(t_s)])
            hws = np.concatenate([hws, self.object_hw_scale])
            logs = np.concatenate([logs, self.object_log_radiance])
        uv, iz, vis = project_segments_px(segs, self._pinhole, T_world_cam)
        table = np.empty((int(vis.sum()), 8))
        table[:, 0:2] = uv[vis, 0]
        table[:, 2:4] = uv[vis, 1]
        table[:, 4:6] = iz[vis]
        table[:, 6] = hws[vis]
        table[:, 7] = logs[vis]
        return table

    def render(
        self, T_world_cam: np.ndarray, t_s: float, out: np.ndarray | None = None
    ) -> np.ndarray:
        """Log radiance (H, W) float32 seen from ``T_world_cam`` at time ``t_s``."""
        cam = self.camera
        if out is None:
            out = np.empty((cam.height, cam.width), np.float32)
        params = self._background_params(T_world_cam)
        strokes = self.strokes(T_world_cam, t_s)
        if self._lens_maps is None:
            _render_background(out, self.texture, params)
            _draw_strokes(out, self._no_canvas, False, strokes)
            return out
        # through the lens (module docstring): the background ray by ray at each sensor pixel's
        # undistorted position; the strokes on the canvas as coverage and premultiplied radiance
        # (linear in what a pixel integrates), resampled, then laid over it
        mx, my = self._lens_maps
        _render_background_through(out, self.texture, params, self._lens_uv)
        alpha, radiance = self._canvas
        alpha.fill(0.0)
        radiance.fill(0.0)
        _draw_strokes(alpha, radiance, True, strokes)
        _composite(
            out,
            cv2.remap(alpha, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT),
            cv2.remap(radiance, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT),
        )
        return out
