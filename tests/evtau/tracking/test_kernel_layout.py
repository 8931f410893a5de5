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
