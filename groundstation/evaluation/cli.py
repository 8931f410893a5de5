"""``groundstation evaluate --out DIR [--quick]``: the paper's evaluation in one command.

Writes to DIR ``results.json`` (every figure measured), ``report.md`` (the tables, the figures
linked, the paper's numbers beside ours, the machine and the commit) and ``fig4_gaps.png``,
``fig5_trajectory.png``, ``fig6_sweep.png``, ``fig7_lighting.png``. A part that fails is
reported in both files under ``errors``; the other parts still run and the command exits 1.

It lives in the ground station, not in evtau, because Fig. 4–7 fly the whole loop (simulated
vehicle, tracker, guidance, safety), which evtau, the pure library, never imports.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import shlex
import subprocess
import sys
import time
import traceback
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from evtau._cli import _default as _json_default
from evtau._cli import add_common, fail
from groundstation.evaluation import figures, runs
from groundstation.evaluation.report import report_markdown

__all__ = ["evaluate", "main"]

FILES = {
    "fig4": "fig4_gaps.png",
    "fig5": "fig5_trajectory.png",
    "fig6": "fig6_sweep.png",
    "fig7": "fig7_lighting.png",
}


def _commit() -> str:
    here = Path(__file__).resolve().parent
    try:
        r = subprocess.run(
            ["git", "-C", str(here), "describe", "--always", "--dirty"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        )
        return r.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown (not a git checkout)"


def _machine() -> str:
    import numpy

    return (
        f"{platform.machine()}, {os.cpu_count()} cores, {platform.system()} "
        f"{platform.release()}, Python {platform.python_version()}, numpy {numpy.__version__}"
    )


def _budget_text(b: runs.Budget) -> str:
    return (
        f"{b.clutter_seeds} clutter seeds of {b.hover_s:g} s, {b.track_seeds} descent seeds per light, "
        f"{b.sweep_runs} runs per Tg at Tg = {', '.join(f'{t:g}' for t in b.sweep_Tg_s)} s, "
        f"{b.bench_duration_s:g} s benchmark recording"
    )


def _camera(config: str | None, overrides: list[str]) -> tuple[float, float, int, int]:
    from evtau.config import load_config

    cam = load_config(config, overrides).camera
    return cam.fx, cam.fy, cam.width, cam.height


def evaluate(
    out_dir: Path,
    budget: runs.Budget,
    *,
    config: str | None = None,
    overrides: list[str] | None = None,
    command: str = "groundstation evaluate",
    log=print,
) -> dict[str, Any]:
    """Run every part, write the artefacts into ``out_dir``, return what results.json holds."""
    overrides = list(overrides or [])
    out_dir.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    results: dict[str, Any] = {"paper": runs.PAPER, "errors": {}}
    traces: dict[str, Any] = {}

    def part(name: str, fn) -> None:
        t0 = time.perf_counter()
        log(f"[{name}] …")
        try:
            fn()
        except Exception as exc:  # a part that fails is reported; the others still run
            results["errors"][name] = f"{type(exc).__name__}: {exc}"
            log(traceback.format_exc().rstrip())
        log(f"[{name}] {time.perf_counter() - t0:.0f} s")

    def table1() -> None:
        results["table1"] = runs.clutter_lifetimes(budget, config, overrides)

    def table2() -> None:
        results["table2"] = runs.compute_rates(budget)

    def tracking() -> None:
        results["tracking"] = runs.tracking_accuracy(budget, config, overrides)

    def fig4_5() -> None:
        summary, trace = runs.flight(config, overrides)
        traces["good"] = (summary, trace)
        panels = runs.gap_panels(trace, _camera(config, overrides)[0])
        results["fig4"] = {
            "summary": summary,
            "panels": panels,
            "file": figures.fig4_gaps(trace, panels, out_dir / FILES["fig4"]),
        }
        results["fig5"] = {
            **runs.trajectory_figures(trace),
            "file": figures.fig5_trajectory(trace, out_dir / FILES["fig5"]),
        }

    def fig6() -> None:
        rows = runs.tg_sweep(budget, config, overrides)
        results["fig6"] = {"rows": rows, "file": figures.fig6_sweep(rows, out_dir / FILES["fig6"])}

    def fig7() -> None:
        if "good" not in traces:
            raise RuntimeError(
                "the good-light flight (fig4) failed, so there is nothing to compare"
            )
        flights, tr = runs.lighting(config, overrides, traces["good"])
        results["fig7"] = {
            "flights": flights,
            "file": figures.fig7_lighting(tr, _camera(config, overrides), out_dir / FILES["fig7"]),
        }

    for name, fn in (
        ("table2", table2),  # first: the benchmark is timed, the machine is quietest now
        ("table1", table1),
        ("tracking", tracking),
        ("fig4", fig4_5),
        ("fig6", fig6),
        ("fig7", fig7),
    ):
        part(name, fn)
    results["meta"] = {
        "command": command,
        "commit": _commit(),
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "machine": _machine(),
        "budget": asdict(budget),
        "budget_text": _budget_text(budget),
        "config": config,
        "overrides": overrides,
        "wall_s": time.perf_counter() - t_start,
        "files": {k: results[k]["file"] for k in FILES if k in results},
    }
    (out_dir / "results.json").write_text(
        json.dumps(results, indent=1, default=_json_default) + "\n", encoding="utf-8"
    )
    (out_dir / "report.md").write_text(report_markdown(results) + "\n", encoding="utf-8")
    return results


def _tgs(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds like 2,4,6, got {text!r}") from None
    if not values or not all(v > 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected durations > 0 s, got {text!r}")
    return values


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="groundstation evaluate", description=__doc__.split("\n")[0])
    add_common(p)
    p.add_argument("--out", required=True, metavar="DIR", help="write the artefacts here")
    p.add_argument(
        "--quick",
        action="store_true",
        help="a few minutes' version (2 clutter seeds, 1 descent per light, 2 runs per Tg)",
    )
    p.add_argument("--seeds", type=int, help="clutter seeds per scene (Table I)")
    p.add_argument(
        "--hover", type=float, metavar="S", help="each clutter seed's hover, s (Table I)"
    )
    p.add_argument("--runs", type=int, help="runs per Tg (Fig. 6)")
    p.add_argument("--tg", type=_tgs, metavar="S,S,…", help="Fig. 6's Tg values, s")
    args = p.parse_args(argv)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        fail(f"--out {out}: exists and is not a directory")
    budget = runs.QUICK if args.quick else runs.FULL
    try:
        budget = replace(
            budget,
            **{
                k: v
                for k, v in (
                    ("clutter_seeds", args.seeds),
                    ("hover_s", args.hover),
                    ("sweep_runs", args.runs),
                    ("sweep_Tg_s", args.tg),
                )
                if v is not None
            },
        )
    except ValueError as exc:
        fail(str(exc))
    if args.config is not None and not Path(args.config).is_file():
        fail(f"--config {args.config}: no such file")
    try:  # a bad --set fails here, before minutes of work
        _camera(args.config, args.overrides)
    except Exception as exc:
        fail(str(exc))
    command = "groundstation evaluate " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:]))
    results = evaluate(
        out,
        budget,
        config=args.config,
        overrides=args.overrides,
        command=command,
        log=lambda s: print(s, file=sys.stderr, flush=True),
    )
    print(
        f"wrote {out / 'report.md'}, {out / 'results.json'} and {len(results['meta']['files'])} figures"
    )
    if args.json:
        print(
            json.dumps(
                {
                    "out": str(out),
                    "errors": results["errors"],
                    "files": sorted(
                        ["report.md", "results.json", *results["meta"]["files"].values()]
                    ),
                    "wall_s": results["meta"]["wall_s"],
                },
                default=_json_default,
            )
        )
    return 1 if results["errors"] else 0
