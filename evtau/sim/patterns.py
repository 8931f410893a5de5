"""Scene patterns as data: line segments with stroke width and contrast over a textured plane.

A pattern file (``config/patterns/<name>.toml``) holds:

- ``name``, ``description``;
- ``[background]``: the textured plane (ground z = 0 by default, or a wall) — its point, normal,
  mean reflectance and the log-reflectance texture (σ, correlation length, tile size, seed);
- ``[[segment]]``: explicit segments ``a_m``/``b_m`` (world NED, metres), ``width_m`` (stroke width),
  ``contrast`` (log ratio of the stroke's reflectance to the background mean: +1 is e× brighter,
  negative is darker) and ``tracked`` (a line the tracker should follow, vs clutter);
- ``[[grid]]``: a horizontal grid of strokes (a net), ``[[scatter]]``: random short strokes (office
  clutter), both expanded into untracked segments;
- ``[[object]]``: moving strokes (a segment, or a ball when ``a_m == b_m``) with a velocity, repeating
  every ``period_s``.

Every table is validated like the configuration (:func:`evtau._configbase.build`): an unknown key,
wrong type or out-of-range value is refused naming the file and the key (``segment[2].widht``).
Strokes are drawn bottom to top: scatters, explicit segments in file order, grids (a net lies over
what it covers), then moving objects.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from evtau._configbase import ConfigError, Section, build, load_toml, param

__all__ = [
    "BackgroundSpec",
    "Pattern",
    "available_patterns",
    "load_pattern",
    "pattern_path",
]

Vec3 = tuple[float, float, float]
Vec2 = tuple[float, float]


@dataclass(frozen=True)
class BackgroundSpec(Section):
    """The textured plane behind the strokes."""

    point_m: Vec3 = param((0.0, 0.0, 0.0), "A point of the plane, world NED", unit="m")
    normal: Vec3 = param((0.0, 0.0, 1.0), "Plane normal, world NED (either sign)")
    reflectance: float = param(0.3, "Mean linear reflectance of the plane", gt=0.0, le=10.0)
    texture_sigma: float = param(
        0.03, "Standard deviation of the log-reflectance texture", ge=0.0, le=2.0
    )
    texture_scale_m: float = param(
        0.15, "Correlation length of the texture", unit="m", gt=0.0, le=100.0
    )
    texture_tile_m: float = param(
        8.0, "Side of the periodic texture tile", unit="m", gt=0.0, le=1000.0
    )
    texel_m: float = param(0.01, "Texture sample spacing", unit="m", gt=0.0, le=1.0)
    sky: float = param(0.5, "Linear radiance of rays that miss the plane", gt=0.0)
    seed: int = param(0, "Seed of the texture", ge=0)

    def check(self) -> None:
        if math.hypot(*self.normal) < 1e-9:
            raise ConfigError(f"normal = {self.normal} is not allowed; allowed a non-zero vector")
        n = self.texture_tile_m / self.texel_m
        if n > 4096:
            raise ConfigError(
                f"texture_tile_m = {self.texture_tile_m} is out of range; allowed at most "
                f"4096 texels per side (texel_m = {self.texel_m})"
            )


@dataclass(frozen=True)
class SegmentSpec(Section):
    """One straight stroke."""

    a_m: Vec3 = param((0.0, 0.0, 0.0), "First end, world NED", unit="m")
    b_m: Vec3 = param((1.0, 0.0, 0.0), "Second end, world NED", unit="m")
    width_m: float = param(0.045, "Stroke width (tube diameter)", unit="m", gt=0.0, le=10.0)
    contrast: float = param(1.0, "Log reflectance ratio to the background", ge=-10.0, le=10.0)
    tracked: bool = param(False, "A line the tracker follows (ground truth is reported)")
    name: str = param("", "Label, informational")

    def check(self) -> None:
        if math.dist(self.a_m, self.b_m) < 1e-6:
            raise ConfigError(f"b_m = {self.b_m} is not allowed; allowed ≠ a_m (zero length)")


@dataclass(frozen=True)
class GridSpec(Section):
    """A horizontal grid of strokes centred on ``center_m`` (e.g. a safety net)."""

    center_m: Vec3 = param((0.0, 0.0, 0.0), "Centre, world NED", unit="m")
    size_m: Vec2 = param((4.0, 4.0), "Extent along the grid's two axes", unit="m")
    spacing_m: float = param(0.15, "Distance between neighbouring strokes", unit="m", gt=0.005)
    angle_deg: float = param(0.0, "Rotation of the grid about the down axis", unit="deg")
    width_m: float = param(0.012, "Stroke width", unit="m", gt=0.0, le=10.0)
    contrast: float = param(-0.8, "Log reflectance ratio to the background", ge=-10.0, le=10.0)

    def check(self) -> None:
        if min(self.size_m) <= 0.0:
            raise ConfigError(f"size_m = {self.size_m} is out of range; allowed > 0")
        if max(self.size_m) / self.spacing_m > 2000:
            raise ConfigError(f"spacing_m = {self.spacing_m} is out of range; too many strokes")


@dataclass(frozen=True)
class ScatterSpec(Section):
    """Random short strokes on a horizontal plane (office clutter)."""

    center_m: Vec3 = param((0.0, 0.0, 0.0), "Centre of the area, world NED", unit="m")
    size_m: Vec2 = param((4.0, 4.0), "Extent of the area (north, east)", unit="m")
    count: int = param(100, "Number of strokes", ge=1, le=5000)
    length_m: Vec2 = param((0.05, 0.3), "Range of lengths", unit="m", gt=0.0)
    width_m: Vec2 = param((0.01, 0.02), "Range of widths", unit="m", gt=0.0)
    contrast: Vec2 = param((-0.8, 0.8), "Range of contrasts", ge=-10.0, le=10.0)
    seed: int = param(0, "Seed of the placement", ge=0)

    def check(self) -> None:
        for name in ("length_m", "width_m", "contrast"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise ConfigError(f"{name} = {[lo, hi]} is not allowed; allowed [min, max]")
        if min(self.size_m) <= 0.0:
            raise ConfigError(f"size_m = {self.size_m} is out of range; allowed > 0")


@dataclass(frozen=True)
class ObjectSpec(Section):
    """A moving stroke: position ``a_m + velocity·((t − t0_s) mod period_s)``."""

    a_m: Vec3 = param((0.0, 0.0, -1.0), "First end at t0, world NED", unit="m")
    b_m: Vec3 = param((0.0, 0.0, -1.0), "Second end at t0 (= a_m: a ball)", unit="m")
    width_m: float = param(0.2, "Diameter", unit="m", gt=0.0, le=10.0)
    contrast: float = param(1.5, "Log reflectance ratio to the background", ge=-10.0, le=10.0)
    velocity_m_s: Vec3 = param((0.0, 1.0, 0.0), "Velocity, world NED", unit="m/s")
    t0_s: float = param(0.0, "Time at which the object is at a_m/b_m", unit="s")
    period_s: float = param(0.0, "Motion repeats with this period (0: never)", unit="s", ge=0.0)


@dataclass(frozen=True)
class _PatternHeader(Section):
    name: str = param("", "Pattern name")
    description: str = param("", "What the pattern stands for")
    background: BackgroundSpec = field(default_factory=BackgroundSpec)


_LISTS: dict[str, type] = {
    "grid": GridSpec,
    "scatter": ScatterSpec,
    "segment": SegmentSpec,
    "object": ObjectSpec,
}


@dataclass(frozen=True)
class Pattern:
    """A loaded scene. Static strokes (N,) then moving objects (M,)."""

    name: str
    description: str
    source: str
    background: BackgroundSpec
    segments_m: np.ndarray  #: (N, 2, 3) world NED
    widths_m: np.ndarray  #: (N,)
    contrasts: np.ndarray  #: (N,)
    tracked: np.ndarray  #: (N,) bool
    labels: tuple[str, ...]
    objects_m: np.ndarray  #: (M, 2, 3) at t0
    object_widths_m: np.ndarray  #: (M,)
    object_contrasts: np.ndarray  #: (M,)
    object_velocity_m_s: np.ndarray  #: (M, 3)
    object_t0_s: np.ndarray  #: (M,)
    object_period_s: np.ndarray  #: (M,)

    @property
    def tracked_segments_m(self) -> np.ndarray:
        """Segments of the tracked lines, shape (K, 2, 3)."""
        return self.segments_m[self.tracked]

    @property
    def tracked_width_m(self) -> float:
        """The tracked strokes' width (their median), m."""
        return float(np.median(self.widths_m[self.tracked]))

    def object_segments_at(self, t_s: float) -> np.ndarray:
        """Moving objects at time ``t_s``, shape (M, 2, 3)."""
        if len(self.objects_m) == 0:
            return self.objects_m
        dt = t_s - self.object_t0_s
        per = self.object_period_s
        dt = np.where(per > 0.0, np.mod(dt, np.where(per > 0.0, per, 1.0)), dt)
        return self.objects_m + (dt[:, None] * self.object_velocity_m_s)[:, None, :]


def _patterns_dir() -> Path:
    from evtau.config import config_dir

    return config_dir() / "patterns"


def available_patterns() -> list[str]:
    """Names of the patterns in ``config/patterns/``."""
    return sorted(p.stem for p in _patterns_dir().glob("*.toml"))


def pattern_path(name_or_path: str | Path) -> Path:
    """The file of a pattern given by name (``landing_pad``) or path."""
    s = str(name_or_path)
    if s.endswith(".toml") or "/" in s or "\\" in s:
        return Path(s)
    p = _patterns_dir() / f"{s}.toml"
    if not p.exists():
        raise ConfigError(
            f"sim.scene = {s!r}: no pattern {p}; available: {', '.join(available_patterns())}"
        )
    return p


def _grid_segments(g: GridSpec) -> list[tuple[np.ndarray, np.ndarray]]:
    c = np.asarray(g.center_m, dtype=float)
    a = math.radians(g.angle_deg)
    e1 = np.array([math.cos(a), math.sin(a), 0.0])
    e2 = np.array([-math.sin(a), math.cos(a), 0.0])
    out = []
    for ex, ey, sx, sy in ((e1, e2, g.size_m[0], g.size_m[1]), (e2, e1, g.size_m[1], g.size_m[0])):
        n = int(math.floor(sy / g.spacing_m)) + 1
        offsets = (np.arange(n) - (n - 1) / 2.0) * g.spacing_m
        for o in offsets:
            out.append((c + o * ey - 0.5 * sx * ex, c + o * ey + 0.5 * sx * ex))
    return out


def _scatter_segments(s: ScatterSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(s.seed)
    n = s.count
    centre = np.asarray(s.center_m, dtype=float)
    mid = centre + np.stack(
        [
            rng.uniform(-0.5, 0.5, n) * s.size_m[0],
            rng.uniform(-0.5, 0.5, n) * s.size_m[1],
            np.zeros(n),
        ],
        axis=1,
    )
    ang = rng.uniform(0.0, np.pi, n)
    length = rng.uniform(*s.length_m, n)
    d = np.stack([np.cos(ang), np.sin(ang), np.zeros(n)], axis=1) * (0.5 * length)[:, None]
    seg = np.stack([mid - d, mid + d], axis=1)
    return seg, rng.uniform(*s.width_m, n), rng.uniform(*s.contrast, n)


def load_pattern(name_or_path: str | Path) -> Pattern:
    """Load and validate a pattern file (by name in ``config/patterns/`` or by path).

    Raises :class:`ConfigError` naming the file and the key of any problem.
    """
    path = pattern_path(name_or_path)
    src = str(path)
    data: dict[str, Any] = load_toml(path)
    sources = {"": src}
    lists: dict[str, list[Any]] = {}
    for key in _LISTS:
        if key in data:
            value = data.pop(key)
            if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
                raise ConfigError(f"{src}: {key} must be an array of tables ([[{key}]])")
            lists[key] = value
    try:
        header = build(_PatternHeader, data, sources)
    except ConfigError as exc:
        msg = str(exc)
        if "unknown key" in msg:
            msg += ", " + ", ".join(_LISTS)
        raise ConfigError(msg) from None
    specs = {
        key: [
            build(cls, item, sources, f"{key}[{i}].") for i, item in enumerate(lists.get(key, []))
        ]
        for key, cls in _LISTS.items()
    }
    segs: list[np.ndarray] = []
    widths: list[float] = []
    contrasts: list[float] = []
    tracked: list[bool] = []
    labels: list[str] = []
    for s in specs["scatter"]:
        seg, w, c = _scatter_segments(s)
        segs.extend(seg)
        widths.extend(w.tolist())
        contrasts.extend(c.tolist())
        tracked.extend([False] * len(w))
        labels.extend(["scatter"] * len(w))
    for s in specs["segment"]:
        segs.append(np.array([s.a_m, s.b_m], dtype=float))
        widths.append(s.width_m)
        contrasts.append(s.contrast)
        tracked.append(s.tracked)
        labels.append(s.name)
    for g in specs["grid"]:
        for a, b in _grid_segments(g):
            segs.append(np.stack([a, b]))
            widths.append(g.width_m)
            contrasts.append(g.contrast)
            tracked.append(False)
            labels.append("grid")
    if not segs:
        raise ConfigError(
            f"{src}: a pattern needs at least one [[segment]], [[grid]] or [[scatter]]"
        )
    obj = specs["object"]
    return Pattern(
        name=header.name or path.stem,
        description=header.description,
        source=src,
        background=header.background,
        segments_m=np.asarray(segs, dtype=float).reshape(-1, 2, 3),
        widths_m=np.asarray(widths, dtype=float),
        contrasts=np.asarray(contrasts, dtype=float),
        tracked=np.asarray(tracked, dtype=bool),
        labels=tuple(labels),
        objects_m=np.array([[o.a_m, o.b_m] for o in obj], dtype=float).reshape(-1, 2, 3),
        object_widths_m=np.array([o.width_m for o in obj], dtype=float),
        object_contrasts=np.array([o.contrast for o in obj], dtype=float),
        object_velocity_m_s=np.array([o.velocity_m_s for o in obj], dtype=float).reshape(-1, 3),
        object_t0_s=np.array([o.t0_s for o in obj], dtype=float),
        object_period_s=np.array([o.period_s for o in obj], dtype=float),
    )
