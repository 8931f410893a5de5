"""``evtau bench sim --json``: one JSON object as the last line, faster than real time."""

import json

from evtau.cli import main
from evtau.sim.bench import descent_speed_m_s


def test_descent_profile_is_the_tau_gap_rate():
    # shared/DESIGN.md: peak |χ'| for k = 0.5 is 8|χ0| / (3√3 Tg) at t = Tg/√3
    Tg, d = 2.0, 1.5
    peak = descent_speed_m_s(Tg / 3**0.5, d, Tg, 0.5)
    assert abs(peak - 8 * d / (3 * 3**0.5 * Tg)) < 1e-12
    assert descent_speed_m_s(0.0, d, Tg, 0.5) == 0.0 and descent_speed_m_s(Tg, d, Tg, 0.5) == 0.0
    # integral of the speed is the distance
    n = 20000
    total = sum(descent_speed_m_s((i + 0.5) * Tg / n, d, Tg, 0.5) for i in range(n)) * Tg / n
    assert abs(total - d) < 1e-6


def test_bench_prints_json_last(capsys):
    assert main(["bench", "sim", "--json", "--set", "guidance.Tg_s=0.3"]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    result = json.loads(last)
    assert result["realtime_factor_good"] > 0 and result["realtime_factor_dark"] > 0
    assert result["events_dark"] > result["events_good"] > 0


def test_bench_rejects_bad_flags(capsys):
    import pytest

    with pytest.raises(SystemExit) as info:
        main(["bench", "sim", "--set", "sim.lighting=dusk"])
    assert info.value.code != 0
    assert "sim.lighting" in capsys.readouterr().err
