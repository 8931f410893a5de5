"""``report.md``: the evaluation's tables and figures, the paper's numbers beside ours."""

from __future__ import annotations

from typing import Any

from groundstation.evaluation.runs import PAPER

__all__ = ["pct", "report_markdown"]

_SCENES = {"flying_object": "Flying object", "office": "Office", "safety_net": "Safety net"}


def pct(x: float) -> str:
    """A fraction as the report writes it: ``0.9862`` → ``98.6 %``."""
    return f"{100 * x:.1f} %"


def _f(x: Any, spec: str = ".2f") -> str:
    return "—" if x is None else format(float(x), spec)


def _table1(r: dict[str, Any]) -> list[str]:
    out = [
        "| scene | paper: duration, lifetime | here: duration | lifetime, mean of seeds | worst seed | false tracked, worst |",
        "|---|---|---|---|---|---|",
    ]
    for scene, row in r.items():
        p = PAPER["table1"][scene]
        out.append(
            f"| {_SCENES.get(scene, scene)} | {p['duration_s']:g} s, {p['lifetime_s']:g} s "
            f"({pct(p['lifetime'])}) | {row['duration_s']:g} s hover | "
            f"{row['lifetime_s_mean']:.2f} s ({pct(row['lifetime_mean'])}) | "
            f"{pct(row['lifetime_worst'])} | {pct(row['false_tracked_max'])} |"
        )
    return out


def _table2(r: dict[str, Any]) -> list[str]:
    pp = PAPER["table2"]
    out = [
        "| | Method 1 | Method 2 | ours |",
        "|---|---|---|---|",
        "| paper, line extraction (VIM3) | "
        + " | ".join(f"{pp[m]['refresh_hz']:g} Hz" for m in ("method1", "method2", "ours"))
        + " |",
        "| paper, + TTC guidance | "
        + " | ".join(f"{pp[m]['commands_per_s']:g} Hz" for m in ("method1", "method2", "ours"))
        + " |",
    ]
    rows = (
        ("here, line-set refreshes per s of compute", "refresh_hz", ".0f", ""),
        ("here, + the velocity command", "commands_per_s", ".0f", ""),
        ("here, events digested per s (M)", "events_per_s", ".2f", "M"),
        ("CPU s per s of recording", "cpu_s_per_s", ".3f", ""),
        ("event → estimate, p99 (ms)", "event_to_estimate_p99_ms", ".1f", ""),
        ("error against the truth (px)", "error_px", ".2f", ""),
        ("worst line within the gate, share of refreshes", "lifetime_truth", "pct", ""),
    )
    for label, key, spec, scale in rows:
        cells = []
        for m in ("method1", "method2", "ours"):
            v = r[m][key]
            if spec == "pct":
                cells.append(pct(v))
            else:
                cells.append(_f(v / 1e6 if scale == "M" else v, spec))
        out.append(f"| {label} | " + " | ".join(cells) + " |")
    return out


def _header(results: dict[str, Any]) -> list[str]:
    m = results["meta"]
    lines = [
        "# The paper's evaluation, reproduced on the simulator",
        "",
        f"`{m['command']}` — commit `{m['commit']}`, {m['date']}, {m['machine']}; "
        f"budget: {m['budget_text']}; {m['wall_s']:.0f} s.",
        "",
        "Pose errors and `tracking_error_px` are measured against the simulator's truth; "
        "`canny_error_px` is the paper's measure (Canny edge pixels of the APS frames to the "
        "tracked line); gaps marked *self* are the servo's own, from the tracked lines. Rates are "
        "compute-bound on this machine, one core; the paper's are averages on a Khadas VIM3.",
        "",
    ]
    if results.get("errors"):
        lines += ["## Parts that failed", ""]
        lines += [f"- **{k}**: {v}" for k, v in results["errors"].items()]
        lines.append("")
    return lines


def _section_table1(results: dict[str, Any]) -> list[str]:
    t1 = next(iter(results["table1"].values()))
    return [
        "## Table I: lifetimes in clutter",
        "",
        *_table1(results["table1"]),
        "",
        f"The worst of the pattern's {t1['lines']} lines per seed, tracked and within "
        f"{t1['gate_px']:g} px of its true line, the pattern's segments known; seeds "
        f"0–{len(t1['seeds']) - 1}.",
        "",
    ]


def _section_table2(results: dict[str, Any]) -> list[str]:
    t2 = results["table2"]
    return [
        "## Table II: rates, the same 4 lines on the same recording",
        "",
        *_table2(t2),
        "",
        f"Synthetic recording, {t2['recording_events_per_s'] / 1e6:.2f} M events/s, "
        f"{t2['duration_s']:.2f} s. Events digested per second, compute-bound: ours / "
        f"Method 2 = **{t2['ratio_vs_method2']:.2f}×** (the paper's rates: 5.1×), ours / "
        f"Method 1 = {t2['ratio_vs_method1']:.2f}×.",
        "",
    ]


def _section_tracking(results: dict[str, Any]) -> list[str]:
    lines = [
        "## Tracking accuracy, 1.5 m descent",
        "",
        "| light | paper | canny_error_px | tracking_error_px (truth) | line fitted to the Canny pixels, to ours | worst lifetime |",
        "|---|---|---|---|---|---|",
    ]
    for light, r in results["tracking"].items():
        lines.append(
            f"| {light} | < {PAPER['tracking_error_px']:g} px | {r['canny_error_px']:.2f} px "
            f"| {r['tracking_error_px']:.2f} px | {r['canny_line_error_px']:.2f} px | "
            f"{pct(r['lifetime_worst'])} |"
        )
    return [
        *lines,
        "",
        "Canny marks a stroke's two edges, half a stroke width from the centre line the "
        "tracker follows, so `canny_error_px` cannot fall below the half width.",
        "",
    ]


def _section_fig4(results: dict[str, Any]) -> list[str]:
    f4 = results["fig4"]
    s = f4["summary"]
    lines = [
        "## Fig. 4: gaps along the default maneuver",
        "",
        f"![Fig. 4]({f4['file']})",
        "",
        f"Tg = {s['Tg_s']:g} s, {s['state']}. At Tg, mean over the lines: ρ gap "
        f"{_f(s.get('gap_error_rho_px'))} px (self), {_f(s.get('true_gap_error_rho_px'))} px "
        f"(true pose); θ gap {_f(s.get('gap_error_theta_deg'))}° (self), "
        f"{_f(s.get('true_gap_error_theta_deg'))}° (true). Paper: "
        f"{PAPER['gap_rho_px']:g} px and {PAPER['gap_theta_deg']:g}°.",
        "",
        "| gap | line | at launch | at Tg | reference at Tg | rms from the reference to Tg |",
        "|---|---|---|---|---|---|",
    ]
    for name, p in f4["panels"].items():
        lines.append(
            f"| {name} | {p['line'] + 1} | {p['at_launch']:+.2f} {p['unit']} | "
            f"{p['at_tg']:+.2f} {p['unit']} | {p['reference_at_tg']:+.2f} {p['unit']} | "
            f"{p['rms_from_reference']:.2f} {p['unit']} |"
        )
    return [*lines, ""]


def _section_fig5(results: dict[str, Any]) -> list[str]:
    f5 = results["fig5"]
    s = results["fig4"]["summary"] if "fig4" in results else {}
    return [
        "## Fig. 5: trajectory and distance to the goal",
        "",
        f"![Fig. 5]({f5['file']})",
        "",
        f"From {f5['start_distance_m']:.2f} m away: {100 * f5['distance_at_tg_m']:.1f} cm at "
        f"Tg, {100 * f5['final_distance_m']:.1f} cm when done (truth; paper: "
        f"{100 * PAPER['pose_error_m']:.1f} cm after Tg = 2 s, OptiTrack); path "
        f"{f5['path_length_m']:.2f} m, peak command {_f(s.get('peak_speed_m_s'))} m/s.",
        "",
    ]


def _section_fig6(results: dict[str, Any]) -> list[str]:
    f6 = results["fig6"]
    lines = [
        "## Fig. 6: pose error against Tg",
        "",
        f"![Fig. 6]({f6['file']})",
        "",
        "| Tg | done | refused / failed | at Tg, mean ± std | settled | ρ gap self / true |",
        "|---|---|---|---|---|---|",
    ]
    for Tg, r in f6["rows"].items():
        lines.append(
            f"| {Tg} s | {r['runs']} | {r['refused']} / {r['failed']} | "
            f"{100 * r['pose_error_tg_m']:.1f} ± {100 * r['pose_error_tg_std_m']:.1f} cm | "
            f"{100 * r['pose_error_settled_m']:.1f} cm | "
            f"{_f(r['gap_error_rho_px'])} / {_f(r['true_gap_error_rho_px'])} px |"
        )
    notes = [r["refused_reason"] for r in f6["rows"].values() if r.get("refused_reason")]
    if notes:
        lines += ["", f"Refused by the preflight: {notes[0]}"]
    return [*lines, ""]


def _section_fig7(results: dict[str, Any]) -> list[str]:
    f7 = results["fig7"]
    lines = [
        "## Fig. 7: good and dark lighting",
        "",
        f"![Fig. 7]({f7['file']})",
        "",
        "| light | maneuver | at Tg | settled | ρ gap (self) |",
        "|---|---|---|---|---|",
    ]
    for light, r in f7["flights"].items():
        at_tg = r.get("pose_error_tg_m")
        lines.append(
            f"| {light} | {r['state']} | "
            f"{'—' if at_tg is None else f'{100 * at_tg:.1f} cm'} | "
            f"{100 * r['pose_error_settled_m']:.1f} cm | {_f(r.get('gap_error_rho_px'))} px |"
        )
    return [*lines, ""]


_SECTIONS = (
    ("table1", _section_table1),
    ("table2", _section_table2),
    ("tracking", _section_tracking),
    ("fig4", _section_fig4),
    ("fig5", _section_fig5),
    ("fig6", _section_fig6),
    ("fig7", _section_fig7),
)
"""The report's sections in order, each written when its part ran."""


def report_markdown(results: dict[str, Any]) -> str:
    """The whole report from ``results`` (what results.json holds): a section per part that ran."""
    lines = _header(results)
    for key, section in _SECTIONS:
        if key in results:
            lines += section(results)
    return "\n".join(lines)
