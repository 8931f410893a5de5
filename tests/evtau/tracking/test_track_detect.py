"""`evtau track FILE --detect N`: a recording tracked without typing its lines (#21)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from evtau.geometry.lines import closest_representation

EXAMPLE = "camera.calibration=cameras/davis346_example.toml"


def _record(path, overrides):
    """1.5 s of the simulated pad, the vehicle swaying and yawing over it (`evtau track sim
    --motion hover`), as an .npz file; the true lines at its end."""
    from evtau.config import load_config
    from evtau.sim.simulation import Simulation
    from evtau.tracking.cli import _hover_command

    sim = Simulation(load_config(None, list(overrides)))
    chunks = []
    for i in range(750):
        sim.set_velocity_body(*_hover_command(i * 0.002))
        chunks.append(sim.advance(0.002).events)
    np.savez(path, events=np.concatenate(chunks))
    gt = sim.ground_truth()
    return gt.hough_px[gt.tracked]


@pytest.mark.parametrize("overrides", [(), (EXAMPLE,)], ids=["pinhole", "example lens"])
def test_detect_finds_the_pads_lines_and_tracks_them_to_the_end(tmp_path, capsys, overrides):
    from evtau.tracking.cli import main

    path = tmp_path / "pad.npz"
    truth = _record(path, overrides)
    sets = [a for o in overrides for a in ("--set", o)]
    assert main([str(path), "--detect", "4", *sets, "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    final = np.array(out["final_lines_px"])
    assert out["n_lines"] == 4 and out["lifetime"]["min"] > 0.95, out[
        "lifetime"
    ]  # measured ≥ 0.977
    for line in truth:  # every stroke's centre, found and followed: within a pixel at the end
        near = np.array([closest_representation(line, f) for f in final])
        d = np.abs(near - line)
        best = int(np.argmin(d[:, 1] + 10 * d[:, 0]))
        assert d[best, 1] < 1.0 and np.degrees(d[best, 0]) < 1.0, (line, final)  # measured 0.5


def test_detect_says_how_many_it_found_when_asked_for_more(tmp_path, capsys):
    from evtau.tracking.cli import main

    path = tmp_path / "pad.npz"
    _record(path, ())
    assert main([str(path), "--detect", "60"]) == 2
    assert "--detect 60: found only" in capsys.readouterr().err
    assert main([str(path), "--detect", "4", "--lines", "0,0"]) == 2
    assert "give one of them" in capsys.readouterr().err
