"""``groundstation evaluate``: every artefact written, consistent with results.json, and the
figures it reports are the real pipeline's (a tiny budget: the real tracker, the noisy state)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from groundstation.evaluation import cli, runs
from groundstation.evaluation.report import pct

FIGURES = ("fig4_gaps.png", "fig5_trajectory.png", "fig6_sweep.png", "fig7_lighting.png")


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("evaluate")
    rc = cli.main(
        ["--quick", "--seeds", "1", "--hover", "2", "--runs", "1", "--tg", "3,6"]
        + ["--out", str(out), "--json"]
    )
    return rc, out, json.loads((out / "results.json").read_text(encoding="utf-8"))


def test_quick_evaluation_writes_every_artefact(quick):
    rc, out, r = quick
    assert r["errors"] == {} and rc == 0
    import cv2

    for name in FIGURES:
        img = cv2.imread(str(out / name))
        assert img is not None, name
        assert img.shape[0] > 300 and img.shape[1] > 500, (name, img.shape)
        assert img.std() > 10, f"{name} is blank"  # something is drawn on it
    assert r["meta"]["files"] == {
        "fig4": FIGURES[0],
        "fig5": FIGURES[1],
        "fig6": FIGURES[2],
        "fig7": FIGURES[3],
    }
    assert r["meta"]["budget"]["clutter_seeds"] == 1 and r["meta"]["budget"]["sweep_runs"] == 1
    assert r["meta"]["budget"]["hover_s"] == 2.0
    assert all(t["duration_s"] == 2.0 for t in r["table1"].values())
    assert r["meta"]["commit"]


def test_report_states_what_results_json_holds(quick):
    _, out, r = quick
    md = (out / "report.md").read_text(encoding="utf-8")
    for name in FIGURES:
        assert f"]({name})" in md
    rows: dict[str, str] = {}  # a table's row by its first cell, the first table that has it
    for line in md.splitlines():
        if line.startswith("|"):
            rows.setdefault(line.split("|")[1].strip(), line)
    for scene, label in (
        ("flying_object", "Flying object"),
        ("office", "Office"),
        ("safety_net", "Safety net"),
    ):
        t = r["table1"][scene]
        assert pct(t["lifetime_mean"]) in rows[label] and pct(t["lifetime_worst"]) in rows[label]
    t2 = r["table2"]
    assert f"**{t2['ratio_vs_method2']:.2f}×**" in md
    assert f"{t2['ours']['refresh_hz']:.0f}" in rows["here, line-set refreshes per s of compute"]
    for Tg, row in r["fig6"]["rows"].items():
        assert f"{100 * row['pose_error_tg_m']:.1f} ± " in rows[f"{Tg} s"]
    f5 = r["fig5"]
    assert f"{100 * f5['distance_at_tg_m']:.1f} cm at Tg" in md
    for light in ("good", "dark"):
        assert f"{r['tracking'][light]['tracking_error_px']:.2f} px" in rows[light]


def test_quick_evaluation_figures_are_the_pipelines(quick):
    """The figures come from flights that closed their gaps and trackers that held their lines
    (bounds well outside the README's: a broken pipeline, not noise, fails them)."""
    _, _, r = quick
    s = r["fig4"]["summary"]
    assert s["state"] == "done"
    main = r["fig4"]["panels"]["main_rho"]
    assert abs(main["at_tg"]) < 0.3 * abs(main["at_launch"])
    assert set(r["fig4"]["panels"]) == {"main_rho", "theta", "best_rho", "worst_rho"}
    # README: 5.8 cm at Tg on the default maneuver; 3.3-6.7 cm means over Tg (20 runs each)
    assert r["fig5"]["distance_at_tg_m"] < 0.08 and r["fig5"]["start_distance_m"] > 1.0
    assert r["fig5"]["distance_at_tg_m"] == pytest.approx(s["pose_error_tg_m"], abs=0.02)
    for Tg in ("3", "6"):
        row = r["fig6"]["rows"][Tg]
        assert row["runs"] == 1 and row["pose_error_tg_m"] < 0.10
    assert r["fig7"]["flights"]["dark"]["state"] == "done"
    # README: 0.32 / 0.53 px against the truth; Canny 3.35 / 3.27 px, the strokes' half width
    # (3.3 px over the descent), not the centre line
    for light, bound in (("good", 0.5), ("dark", 0.75)):
        assert r["tracking"][light]["tracking_error_px"] < bound
        assert 2.8 < r["tracking"][light]["canny_error_px"] < 3.8
        assert r["tracking"][light]["canny_line_error_px"] < 1.0
    for t in r["table1"].values():  # README: worst seed of 16 at 96.7 %; this is seed 0
        assert 0.9 < t["lifetime_worst"] <= 1.0
    t2 = r["table2"]
    assert t2["ratio_vs_method2"] > 1.0
    assert t2["ours"]["error_px"] < t2["method2"]["error_px"] < t2["method1"]["error_px"]


def test_a_failed_part_is_reported_and_the_rest_still_written(tmp_path, monkeypatch):
    def boom(*_a, **_k):
        raise RuntimeError("simulated failure")

    for name in ("compute_rates", "clutter_lifetimes", "tracking_accuracy", "tg_sweep", "flight"):
        monkeypatch.setattr(runs, name, boom)
    rc = cli.main(["--quick", "--out", str(tmp_path)])
    assert rc == 1
    r = json.loads((tmp_path / "results.json").read_text(encoding="utf-8"))
    assert set(r["errors"]) == {"table1", "table2", "tracking", "fig4", "fig6", "fig7"}
    assert "simulated failure" in r["errors"]["table2"]
    assert "fig4" in r["errors"]["fig7"]  # says why it could not run
    md = (tmp_path / "report.md").read_text(encoding="utf-8")
    assert "## Parts that failed" in md and "simulated failure" in md


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--tg", "0,2"], "--tg"),
        (["--seeds", "0"], "clutter_seeds"),
        (["--hover", "0"], "hover"),
        (["--set", "guidance.Tg_s=-1"], "Tg_s"),
        (["--config", "/nonexistent.toml"], "/nonexistent.toml"),
    ],
)
def test_bad_arguments_are_refused_before_any_work(tmp_path, capsys, argv, message):
    with pytest.raises(SystemExit) as e:
        cli.main([*argv, "--out", str(tmp_path / "o")])
    assert e.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_out_that_is_a_file_is_refused(tmp_path, capsys):
    f = tmp_path / "x"
    f.write_text("")
    with pytest.raises(SystemExit):
        cli.main(["--out", str(f)])
    assert "not a directory" in capsys.readouterr().err


def test_gap_panels_pick_the_best_and_worst_coupled_gaps():
    from groundstation.headless import FlightTrace

    t = np.linspace(0.0, 4.0, 401)
    g0 = np.array([0.2, 0.5, 0.1, 0.3, -0.3, -0.2])  # θ₁ ρ₁ θ₂ ρ₂ θ₃ ρ₃; main ρ = index 1
    closed = np.array([0.0, 0.0, 0.0, 0.5, 0.0, 0.1])  # ρ₂ keeps half, ρ₃ a tenth at Tg
    decay = np.clip(1 - t / 3.0, 0, 1)[:, None]
    gaps = g0 * (decay + (1 - decay) * closed)
    tr = FlightTrace(gap_t_s=t, gaps=gaps, ref_gaps=g0 * decay, main_gap=1, Tg_s=3.0)
    p = runs.gap_panels(tr, 200.0)
    assert p["main_rho"]["index"] == 1 and p["theta"]["index"] == 4  # |−0.3| largest θ
    assert p["best_rho"]["index"] == 5 and p["worst_rho"]["index"] == 3
    assert p["worst_rho"]["at_tg"] == pytest.approx(0.15 * 200.0, rel=1e-2)
    assert p["main_rho"]["rms_from_reference"] == pytest.approx(0.0, abs=1e-9)
