"""The paper's Fig. 4–7 drawn from our runs (matplotlib, written as PNG; no display needed).

Colours follow the paper: the tau reference in red, the measured gap in blue.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from groundstation.headless import FlightTrace

__all__ = ["fig4_gaps", "fig5_trajectory", "fig6_sweep", "fig7_lighting"]

_DPI = 110
_PANELS = (
    ("main_rho", "a) main ρ gap χ(t)"),
    ("theta", "b) a θ gap"),
    ("best_rho", "c) best-closed coupled ρ gap"),
    ("worst_rho", "d) worst-closed coupled ρ gap"),
)


def _figure(w: float, h: float):
    from matplotlib.figure import Figure

    return Figure(figsize=(w, h), dpi=_DPI, layout="constrained")


def _save(fig, path: Path) -> str:
    fig.savefig(path)
    return path.name


def fig4_gaps(trace: FlightTrace, panels: dict[str, Any], path: Path) -> str:
    """Four gaps of one maneuver against their intrinsic-tau references (unit focal length)."""
    fig = _figure(9.0, 6.0)
    axes = fig.subplots(2, 2, sharex=True).ravel()
    t = trace.gap_t_s
    for ax, (key, title) in zip(axes, _PANELS, strict=True):
        if key not in panels:
            ax.set_visible(False)
            continue
        i = panels[key]["index"]
        ax.plot(t, trace.ref_gaps[:, i], color="tab:red", lw=1.6, label="tau reference")
        ax.plot(t, trace.gaps[:, i], color="tab:blue", lw=1.2, label="measured")
        ax.axvline(trace.Tg_s, color="0.4", ls=":", lw=1.0)
        ax.axhline(0.0, color="0.8", lw=0.8)
        p = panels[key]
        ax.set_title(
            f"{title}, line {p['line'] + 1}: at Tg {p['at_tg']:+.2f} {p['unit']}", fontsize=9
        )
        ax.set_ylabel("rad" if p["kind"] == "theta" else "normalized (f = 1)")
    for ax in axes[2:]:
        ax.set_xlabel("seconds since launch (dotted: Tg)")
    axes[0].legend(fontsize=8, loc="best")
    fig.suptitle(f"Gaps along the maneuver, Tg = {trace.Tg_s:g} s (cf. paper Fig. 4)", fontsize=10)
    return _save(fig, path)


def _ned_up(p: np.ndarray) -> np.ndarray:
    """NED positions (N, 3) as north, east, up for plotting."""
    p = np.asarray(p, dtype=float)
    return np.column_stack([p[:, 0], p[:, 1], -p[:, 2]])


def fig5_trajectory(trace: FlightTrace, path: Path) -> str:
    """Left: the 3-D trajectory (truth, and the vehicle's estimate); right: the distance to the
    goal along the maneuver."""
    fig = _figure(10.0, 4.4)
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    p = _ned_up(trace.true_position_m)
    e = _ned_up(trace.estimate_position_m)
    g = _ned_up(trace.goal_position_m[None, :])[0]
    ax3.plot(p[:, 0], p[:, 1], p[:, 2], color="tab:blue", lw=1.5, label="truth")
    ax3.plot(e[:, 0], e[:, 1], e[:, 2], color="tab:orange", lw=0.8, ls="--", label="estimate")
    ax3.scatter(*p[0], color="k", s=18, label="start")
    ax3.scatter(*g, color="tab:red", marker="x", s=40, label="goal")
    ax3.set_xlabel("north (m)")
    ax3.set_ylabel("east (m)")
    ax3.set_zlabel("up (m)")
    ax3.legend(fontsize=7, loc="upper left")
    ax = fig.add_subplot(1, 2, 2)
    t = np.asarray(trace.t_s)
    d = np.linalg.norm(np.asarray(trace.true_position_m) - trace.goal_position_m, axis=1)
    ax.plot(t, 100 * d, color="tab:blue")
    ax.axvline(trace.Tg_s, color="0.4", ls=":", lw=1.0)
    ax.set_xlabel("seconds since launch (dotted: Tg)")
    ax.set_ylabel("distance to the goal (cm, truth)")
    ax.set_yscale("log")
    fig.suptitle("3-D trajectory and distance to the goal (cf. paper Fig. 5)", fontsize=10)
    return _save(fig, path)


def fig6_sweep(rows: dict[str, dict[str, Any]], path: Path) -> str:
    """Mean pose error at Tg (± one standard deviation, each run a dot) and settled, by Tg."""
    fig = _figure(6.0, 4.0)
    ax = fig.add_subplot(1, 1, 1)
    tg = np.array([float(k) for k in rows])
    mean = np.array([100 * r["pose_error_tg_m"] for r in rows.values()])
    std = np.array([100 * r["pose_error_tg_std_m"] for r in rows.values()])
    settled = np.array([100 * r["pose_error_settled_m"] for r in rows.values()])
    ax.errorbar(tg, mean, yerr=std, color="tab:blue", marker="o", capsize=3, label="at Tg")
    for T, r in zip(tg, rows.values(), strict=True):
        ys = 100 * np.asarray(r["pose_errors_tg_m"])
        ax.scatter(np.full(ys.shape, T + 0.12), ys, color="tab:blue", s=6, alpha=0.4)
    ax.plot(tg, settled, color="tab:green", marker="s", ms=4, ls="--", label="settled")
    for T, r in zip(tg, rows.values(), strict=True):
        if r.get("refused") or r.get("failed"):
            ax.annotate(
                f"{r['refused']} refused, {r['failed']} failed",
                (T, 0.0),
                xytext=(0, 4),
                textcoords="offset points",
                fontsize=7,
                ha="center",
                color="tab:red",
            )
    ax.set_xlabel("Tg (s)")
    ax.set_ylabel("pose error (cm, truth)")
    ax.set_ylim(bottom=0.0)
    runs = max((r["runs"] + r["refused"] + r["failed"] for r in rows.values()), default=0)
    ax.set_title(f"Pose error against Tg, {runs} seeds each (cf. paper Fig. 6)", fontsize=10)
    ax.legend(fontsize=8)
    return _save(fig, path)


def _draw_lines(ax, lines: np.ndarray, fx: float, fy: float, w: int, h: int, **style) -> None:
    """Lines (N, 2) normalized (θ, ρ) drawn in centred pixels across a w × h image."""
    from evtau.geometry.lines import hough_from_normalized

    px = hough_from_normalized(np.asarray(lines, dtype=float), fx, fy)
    for k, (th, rho) in enumerate(px):
        c, s = np.cos(th), np.sin(th)
        p0 = np.array([c * rho, s * rho])
        d = np.array([-s, c]) * (w + h)
        seg = np.stack([p0 - d, p0 + d])
        ax.plot(seg[:, 0], seg[:, 1], label=style.pop("label", None) if k == 0 else None, **style)


def fig7_lighting(
    traces: dict[str, FlightTrace], camera: tuple[float, float, int, int], path: Path
) -> str:
    """Good against dark light: the two trajectories (a, b) and each flight's initial and goal
    line features on the virtual image plane (c, d)."""
    fx, fy, w, h = camera
    fig = _figure(10.0, 7.5)
    for col, light in enumerate(("good", "dark")):
        tr = traces[light]
        ax = fig.add_subplot(2, 2, 1 + col, projection="3d")
        p = _ned_up(tr.true_position_m)
        g = _ned_up(tr.goal_position_m[None, :])[0]
        ax.plot(p[:, 0], p[:, 1], p[:, 2], color="tab:blue" if light == "good" else "0.15")
        ax.scatter(*p[0], color="k", s=14)
        ax.scatter(*g, color="tab:red", marker="x", s=36)
        ax.set_xlabel("north (m)", fontsize=8)
        ax.set_ylabel("east (m)", fontsize=8)
        ax.set_zlabel("up (m)", fontsize=8)
        ax.set_title(f"{'ab'[col]}) {light} lighting: trajectory (truth)", fontsize=9)
    for col, (key, title) in enumerate(
        (("initial_lines", "c) initial"), ("goal_lines", "d) goal"))
    ):
        ax = fig.add_subplot(2, 2, 3 + col)
        for light, colour in (("good", "tab:blue"), ("dark", "0.2")):
            lines = getattr(traces[light], key)
            if lines is not None:
                _draw_lines(ax, lines, fx, fy, w, h, color=colour, lw=1.2, label=f"{light} light")
        ax.set_xlim(-w / 2, w / 2)
        ax.set_ylim(h / 2, -h / 2)
        ax.set_aspect("equal")
        ax.set_xlabel("u − cx (px)", fontsize=8)
        ax.set_ylabel("v − cy (px)", fontsize=8)
        ax.set_title(f"{title} line features (virtual plane)", fontsize=9)
        ax.legend(fontsize=7, loc="lower right")
    fig.suptitle("Good and dark lighting (cf. paper Fig. 7)", fontsize=10)
    return _save(fig, path)
