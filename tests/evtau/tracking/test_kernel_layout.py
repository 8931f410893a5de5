"""Issue 21's readability bound on the tracker's code: no function in evtau/tracking longer than
120 lines (its docstring aside), none taking more than about 12 arguments — but for Algorithm 1's
assignment, which the event step inlines with its arrays loose (a numba record costs a reference
count per field read: the event step on records ran at 330–560 ns/event instead of 220–260,
packet.process_packet's docstring)."""

import ast
from pathlib import Path

import evtau.tracking

LOOSE = {
    # (file, function): why it is allowed more arguments / lines
    ("event_tracker.py", "assign_event"): "Algorithm 1's arrays, loose, on the per-event path",
}


def _functions():
    """(file, name, lines without the docstring, arguments) of every function."""
    root = Path(evtau.tracking.__file__).parent
    for path in sorted(root.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef):
                n = node.end_lineno - node.lineno + 1
                first = node.body[0]
                if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                    n -= first.end_lineno - first.lineno + 1
                yield path.name, node.name, n, len(node.args.args)


def test_no_tracking_function_is_long_or_takes_many_arguments_but_the_event_steps():
    long_or_wide = {
        (f, name): (n, args) for f, name, n, args in _functions() if n > 120 or args > 13
    }
    assert set(long_or_wide) <= set(LOOSE), {
        k: v for k, v in long_or_wide.items() if k not in LOOSE
    }
    # the kernel: the packet's records (Lines, Algorithm1, Frames), not its dozens of arrays
    sizes = {(f, name): (n, args) for f, name, n, args in _functions()}
    assert sizes[("packet.py", "process_packet")][1] <= 13


def test_the_kernels_parameter_slots_are_the_configs_fields_the_kernel_reads():
    """Issue 21: the layout is generated from params.py (layout.py), not numbered by hand: every
    slot the kernel reads is a field declared with kernel=, and every such field is read."""
    import re

    from evtau.tracking import layout

    root = Path(evtau.tracking.__file__).parent
    read = set(re.findall(r"prm\[Param\.([A-Z0-9]+)\]", (root / "packet.py").read_text()))
    slots = {p.name for p in layout.Param}
    assert read <= slots, read - slots
    assert slots - read <= {"CX", "CY"}, slots - read  # the principal point: given to helpers
    assert [p.value for p in layout.Param] == list(range(layout.N_PARAMS))
    names = [name for name, _, _ in layout.kernel_fields()]
    assert len(names) == len(set(names)) == layout.N_PARAMS - 2


def test_the_parameter_vector_is_in_the_kernels_units():
    import math

    import numpy as np

    from evtau.config import load_config
    from evtau.tracking.layout import Param, kernel_params, param_names
    from evtau.tracking.tracker import LineTracker

    cfg = load_config(
        overrides=[
            "tracker.algorithm1.aging_ms=33.3",
            "tracker.algorithm1.max_step_deg=4.5",
            "ekf.prediction_std_theta_deg=0.07",
            "tracker.loss.lost_std_px=3.0",
            "tracker.frames.frame_stride=0",
        ]
    )
    tr = LineTracker.from_config(cfg, np.array([[0.0, 10.0], [1.5, -20.0]]))
    prm = tr._prm
    assert np.array_equal(prm, kernel_params(cfg.tracker, cfg.ekf, tr.camera.cx, tr.camera.cy))
    assert (prm[Param.CX], prm[Param.CY]) == (tr.camera.cx, tr.camera.cy)
    assert prm[Param.AGING] == 33_300.0  # ms → the events' µs
    assert prm[Param.MAXSTEP] == math.radians(4.5)  # deg → rad
    assert prm[Param.QTH] == math.radians(0.07) ** 2  # a standard deviation read as a variance
    assert prm[Param.LOSTVAR] == 9.0
    assert prm[Param.STRIDE] == cfg.tracker.frame_events  # 0: a frame every frame_events events
    assert param_names([int(Param.GATE), 99]) == ["Param.GATE", "slot 99"]
