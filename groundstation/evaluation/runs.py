"""The experiments of the paper's Section V, run on the simulator, as plain result dicts.

Each function runs one part of the evaluation and returns what it measured (JSON-ready; flights
also return their :class:`~groundstation.headless.FlightTrace` for the figures). Everything is
measured: pose errors and ``tracking_error_px`` against the simulator's truth, ``canny_error_px``
as the paper measures it (Canny edge pixels of the APS frames to the tracked line), rates
compute-bound on this machine's cores (`evtau bench tracker`); figures the station reports on
itself are named so (``self_reported``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from groundstation.headless import SWEEP_TG_S, FlightTrace, ManeuverSpec, fly, sweep

__all__ = [
    "FULL",
    "PAPER",
    "QUICK",
    "Budget",
    "clutter_lifetimes",
    "compute_rates",
    "flight",
    "lighting",
    "tg_sweep",
    "tracking_accuracy",
]

PAPER: dict[str, Any] = {
    "table1": {  # Table I: duration (s), lifetime (s), %
        "flying_object": {"duration_s": 15.5, "lifetime_s": 14.82, "lifetime": 0.96},
        "office": {"duration_s": 35.06, "lifetime_s": 32.02, "lifetime": 0.91},
        "safety_net": {"duration_s": 18.48, "lifetime_s": 14.58, "lifetime": 0.78},
    },
    "table2": {  # Table II, Khadas VIM3, Hz
        "method1": {"refresh_hz": 38.0, "commands_per_s": 37.0},
        "method2": {"refresh_hz": 68.0, "commands_per_s": 67.0},
        "ours": {"refresh_hz": 348.0, "commands_per_s": 339.0},
    },
    "tracking_error_px": 2.23,  # "lower than 2.23 pixels", Canny edge pixels to tracked lines
    "gap_rho_px": 0.32,  # average ρ and θ gap closing error at Tg (Fig. 4's maneuver)
    "gap_theta_deg": 0.5,
    "pose_error_m": 0.104,  # Fig. 5: 1.5 m in Tg = 2 s, OptiTrack
}
"""The paper's numbers our results are set beside (Section V, Tables I–II, Fig. 4–6)."""


@dataclass(frozen=True)
class Budget:
    """How much of each experiment to run."""

    clutter_seeds: int = 16
    """Table I: seeds 0…N−1 of each clutter scene."""
    hover_s: float = 5.0
    """Table I: each seed's hover in the clutter, s (the paper's sequences: 15.5–35 s)."""
    track_seeds: int = 4
    """The descent tracked in good and dark light (Fig. 7's tracking figures): seeds per light."""
    sweep_runs: int = 20
    """Fig. 6: seeds per Tg (the paper: 20 maneuvers each)."""
    sweep_Tg_s: tuple[float, ...] = SWEEP_TG_S
    bench_duration_s: float = 1.0
    """Table II: the synthetic recording's length for `evtau bench tracker`."""

    def __post_init__(self) -> None:
        for name in ("clutter_seeds", "track_seeds", "sweep_runs"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: expected ≥ 1, got {getattr(self, name)}")
        if not self.sweep_Tg_s or not all(t > 0 for t in self.sweep_Tg_s):
            raise ValueError(f"sweep Tg: expected durations > 0 s, got {self.sweep_Tg_s}")
        if not self.hover_s > 0:
            raise ValueError(f"hover: expected > 0 s, got {self.hover_s}")
        if not self.bench_duration_s > 0:
            raise ValueError(f"bench duration: expected > 0 s, got {self.bench_duration_s}")


FULL = Budget()
"""The paper's scale: 16 clutter seeds, 20 maneuvers per Tg."""
QUICK = Budget(clutter_seeds=2, track_seeds=1, sweep_runs=2, bench_duration_s=0.5)
"""A few minutes' version: every artefact, fewer seeds."""


def clutter_lifetimes(budget: Budget, config: str | None, overrides: list[str]) -> dict[str, Any]:
    """Table I: each clutter scene hovered over seeds 0…N−1 with the pattern's segments known;
    per seed the worst line's lifetime against the truth (tracked and within the gate)."""
    from evtau.tracking.cli import CLUTTER_SCENES, run_sim

    out: dict[str, Any] = {}
    for scene in CLUTTER_SCENES:
        seeds = []
        for seed in range(budget.clutter_seeds):
            r = run_sim(
                scene,
                "good",
                budget.hover_s,
                config_path=config,
                overrides=(*overrides, f"sim.seed={seed}"),
                canny=False,
                record=False,
            )
            seeds.append(
                {
                    "seed": seed,
                    "lifetime": r["lifetime"]["min"],
                    "false_tracked": r["false_tracked"]["max"],
                    "tracking_error_px": r["tracking_error_px"],
                }
            )
        life = np.array([s["lifetime"] for s in seeds])
        duration = float(r["duration_s"])
        out[scene] = {
            "duration_s": duration,
            "lines": r["n_lines"],
            "gate_px": r["gate_px"],
            "lifetime_mean": float(life.mean()),
            "lifetime_worst": float(life.min()),
            "lifetime_s_mean": float(life.mean() * duration),
            "false_tracked_max": float(max(s["false_tracked"] for s in seeds)),
            "seeds": seeds,
        }
    return out


def compute_rates(budget: Budget) -> dict[str, Any]:
    """Table II: ours, Method 2 and Method 1 keeping the same 4 lines current on the same
    recording, compute-bound on one core, with and without the velocity command (`evtau bench
    tracker`, which says how each is timed)."""
    from evtau.tracking.bench import run

    r = run(duration_s=budget.bench_duration_s)
    out: dict[str, Any] = {
        "recording_events_per_s": r["recording_events_per_s"],
        "duration_s": r["duration_s"],
        "ratio_vs_method2": r["ratio_vs_method2"],
        "ratio_vs_method1": r["ratio_vs_method1"],
        "tracker_cost_fit_ns": r["tracker_cost_fit_ns"],
    }
    for name, p in (("ours", ""), ("method2", "method2_"), ("method1", "method1_")):
        out[name] = {
            k: r[p + k]
            for k in (
                "events_per_s",
                "refresh_hz",
                "commands_per_s",
                "cpu_s_per_s",
                "event_to_estimate_p99_ms",
                "error_px",
                "lifetime_truth",
            )
        }
    return out


def _load(config: str | None, overrides: list[str]):
    from evtau.config import load_config

    return load_config(config, overrides)


def flight(
    config: str | None, overrides: list[str], spec: ManeuverSpec | None = None
) -> tuple[dict[str, Any], FlightTrace]:
    """One maneuver with the real tracker (the default one unless ``overrides`` say otherwise):
    the headless summary and its trace (Fig. 4 and 5)."""
    trace = FlightTrace()
    summary = fly(_load(config, overrides), spec or ManeuverSpec(), trace=trace)
    return summary, trace


def gap_panels(trace: FlightTrace, f_px: float) -> dict[str, Any]:
    """Fig. 4's four gaps: the main ρ gap, the θ gap largest at launch, and the coupled ρ gaps
    that closed best and worst by Tg (|gap(Tg)| / |gap(0)|); each with its value at launch and
    at Tg, its reference at Tg, and its rms departure from the reference over [0, Tg]."""
    if trace.gaps is None or trace.main_gap < 0:
        raise ValueError("the flight has no gaps: the maneuver did not run")
    t, g, ref = trace.gap_t_s, trace.gaps, trace.ref_gaps
    k_tg = int(np.searchsorted(t, trace.Tg_s, side="right")) - 1
    k_tg = max(k_tg, 0)
    g0 = g[0]
    rho = [i for i in range(1, g.shape[1], 2) if i != trace.main_gap]
    closed = {i: abs(g[k_tg, i]) / max(abs(g0[i]), 1e-12) for i in rho}
    theta = max(range(0, g.shape[1], 2), key=lambda i: abs(g0[i]))
    picks = {"main_rho": trace.main_gap, "theta": theta}
    if rho:
        picks["best_rho"] = min(rho, key=closed.__getitem__)
        picks["worst_rho"] = max(rho, key=closed.__getitem__)
    within = t <= trace.Tg_s
    out: dict[str, Any] = {}
    for name, i in picks.items():
        unit = np.degrees(1.0) if i % 2 == 0 else f_px  # θ in °, ρ in px
        dev = (g[within, i] - ref[within, i]) if within.any() else np.array([np.nan])
        out[name] = {
            "index": int(i),
            "line": int(i // 2),
            "kind": "theta" if i % 2 == 0 else "rho",
            "unit": "deg" if i % 2 == 0 else "px",
            "at_launch": float(g0[i] * unit),
            "at_tg": float(g[k_tg, i] * unit),
            "reference_at_tg": float(ref[k_tg, i] * unit),
            "rms_from_reference": float(np.sqrt(np.mean(dev**2)) * unit),
        }
    return out


def trajectory_figures(trace: FlightTrace) -> dict[str, Any]:
    """Fig. 5's numbers: the distance to the goal along the maneuver, against the truth."""
    p = np.asarray(trace.true_position_m)
    d = np.linalg.norm(p - trace.goal_position_m, axis=1)
    t = np.asarray(trace.t_s)
    k_tg = max(int(np.searchsorted(t, trace.Tg_s, side="right")) - 1, 0)
    return {
        "start_distance_m": float(d[0]),
        "distance_at_tg_m": float(d[k_tg]),
        "final_distance_m": float(d[-1]),
        "path_length_m": float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))),
        "samples": int(len(t)),
    }


def tg_sweep(budget: Budget, config: str | None, overrides: list[str]) -> dict[str, Any]:
    """Fig. 6: the pose error at Tg against Tg, ``budget.sweep_runs`` seeds each (the preflight
    refuses a Tg the vehicle model misses; such runs are counted, not flown)."""
    rows = sweep(config, overrides, ManeuverSpec(), budget.sweep_runs, Tgs=budget.sweep_Tg_s)
    return {f"{Tg:g}": row for Tg, row in rows.items()}


def tracking_accuracy(budget: Budget, config: str | None, overrides: list[str]) -> dict[str, Any]:
    """The tracking error of the 1.5 m descent in good and dark light: against the analytic
    lines (truth) and as the paper measures it (Canny on the APS frames), mean over seeds."""
    from evtau.tracking.cli import run_sim

    out: dict[str, Any] = {}
    for light in ("good", "dark"):
        runs = [
            run_sim(
                "landing_pad",
                light,
                config_path=config,
                overrides=(*overrides, f"sim.seed={seed}"),
                record=False,
            )
            for seed in range(budget.track_seeds)
        ]
        out[light] = {
            "seeds": len(runs),
            "tracking_error_px": float(np.mean([r["tracking_error_px"] for r in runs])),
            "canny_error_px": float(np.nanmean([r["canny_error_px"] for r in runs])),
            "canny_line_error_px": float(np.nanmean([r["canny_line_error_px"] for r in runs])),
            "lifetime_worst": float(min(r["lifetime"]["min"] for r in runs)),
            "gate_px": runs[0]["gate_px"],
        }
    return out


def lighting(
    config: str | None, overrides: list[str], good: tuple[dict[str, Any], FlightTrace]
) -> tuple[dict[str, Any], dict[str, FlightTrace]]:
    """Fig. 7: the default maneuver in good light (``good``, already flown) and in the dark."""
    dark = flight(config, [*overrides, 'sim.lighting="dark"'])
    summaries = {"good": good[0], "dark": dark[0]}
    keys = ("state", "reason", "pose_error_tg_m", "pose_error_settled_m", "gap_error_rho_px")
    return (
        {light: {k: s.get(k) for k in keys} for light, s in summaries.items()},
        {"good": good[1], "dark": dark[1]},
    )
