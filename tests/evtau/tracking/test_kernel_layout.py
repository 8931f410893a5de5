"""Issue 21's readability bound on the tracker's code: no function in evtau/tracking longer than
120 lines (its docstring aside), none taking more than 12 arguments — but for the two the event step runs through,
which take their arrays loose (a numba record costs a reference count per field read: the event
step on records digested 4.6 M events/s instead of 10.6, packet.process_packet's docstring)."""

import ast
from pathlib import Path

import evtau.tracking

LOOSE = {
    # (file, function): why it is allowed more arguments / lines
    ("packet.py", "process_packet"): "the event step's arrays, loose, at the Python boundary",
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
        (f, name): (n, args) for f, name, n, args in _functions() if n > 120 or args > 12
    }
    assert set(long_or_wide) <= set(LOOSE), {
        k: v for k, v in long_or_wide.items() if k not in LOOSE
    }
    # the exceptions stay what they are now: the event step's loop, not the whole kernel
    lines, _ = long_or_wide[("packet.py", "process_packet")]
    assert lines <= 210, lines


def test_every_parameter_slot_has_one_name_and_the_tracker_fills_each(monkeypatch):
    """The kernel's parameter vector: 0 … N_PARAMS − 1, each slot one P_* name, and every slot
    set by the tracker (a slot it forgot would have been read as 0 by the kernel)."""
    import numpy as np

    from evtau.config import load_config
    from evtau.tracking import packet, tracker
    from evtau.tracking.tracker import LineTracker

    slots = {k: v for k, v in vars(packet).items() if k.startswith("P_")}
    assert sorted(slots.values()) == list(range(packet.N_PARAMS))
    cfg = load_config()
    lines = np.array([[0.0, 10.0], [1.5, -20.0]])
    tr = LineTracker.from_config(cfg, lines)
    assert not np.isnan(tr._prm).any() and len(tr._prm) == packet.N_PARAMS
    monkeypatch.setattr(tracker, "N_PARAMS", packet.N_PARAMS + 1)  # one slot nobody fills
    try:
        LineTracker.from_config(cfg, lines)
    except ValueError as exc:
        assert f"slot {packet.N_PARAMS}" in str(exc)
    else:
        raise AssertionError("an unfilled parameter slot was not reported")
