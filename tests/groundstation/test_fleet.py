"""The fleet's safety rules, without a browser (dashboard/fleet.py, Dashboard._guard): a command
from controls labelled for another vehicle than the selected one is refused; Abort goes to the
vehicle its button named; viewers cannot change the selection."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from evtau.config import load_config
from groundstation.app import build_station
from groundstation.dashboard.app import Dashboard, _Client
from groundstation.dashboard.fleet import Fleet, Member, fleet_markdown


class FakeClient:
    """What _guard and the abort path use of a viser client: its notifications."""

    def __init__(self):
        self.notes: list[str] = []
        self.client_id = -1

    def add_notification(self, title, body, **_):
        self.notes.append(f"{title}: {body}")


def browser_pick(d, name, client_id, between=lambda: None):
    """A browser picking ``name`` in the vehicle dropdown, as viser handles it: the value is
    applied, then the callbacks run (``between`` runs in between)."""
    d.vehicle_dd._impl.value = name
    between()
    for cb in d.vehicle_dd._impl.update_cb:
        cb(SimpleNamespace(client_id=client_id, client=None, target=d.vehicle_dd))


@pytest.fixture
def dash():
    runtimes = {n: build_station(load_config())[0] for n in ("quad1", "quad2")}
    d = Dashboard(None, port=0, fleet=Fleet({n: Member(rt) for n, rt in runtimes.items()}))
    yield d, runtimes
    d.stop()


def test_a_command_from_controls_labelled_for_the_other_vehicle_is_refused(dash):
    d, runtimes = dash
    c = _Client(FakeClient(), operator=True, vehicle="quad1")
    assert d._guard(c)
    d.select_vehicle("quad2")
    assert d.runtime is runtimes["quad2"] and "commands go to **quad2**" in fleet_markdown(d.fleet)
    assert not d._guard(c)  # still labelled quad1: refused, and said so
    assert "now commands quad2, not quad1" in c.client.notes[-1]
    # Abort is never refused: it goes to the vehicle its button named
    aborted = []
    runtimes["quad1"].abort = lambda why: aborted.append(("quad1", why))
    runtimes["quad2"].abort = lambda why: aborted.append(("quad2", why))
    assert d._guard(c, any_vehicle=True)
    d._labelled_runtime(c).abort("operator abort")
    assert aborted == [("quad1", "operator abort")]
    c.vehicle = "quad2"  # relabelled (the update loop does it)
    assert d._guard(c)
    d._labelled_runtime(c).abort("operator abort")
    assert aborted[-1] == ("quad2", "operator abort")


def test_a_viewer_cannot_change_the_selection_and_unknown_names_are_refused(dash):
    d, _ = dash
    viewer = _Client(FakeClient(), operator=False, vehicle="quad1")
    d._clients[7] = viewer
    browser_pick(d, "quad2", client_id=7)
    assert d.fleet.selected == "quad1" and d.vehicle_dd.value == "quad1"
    assert "Read-only" in viewer.client.notes[-1]
    with pytest.raises(ValueError, match="vehicle 'quad3': not one of quad1, quad2"):
        d.select_vehicle("quad3")


def test_an_operators_pick_is_not_undone_by_a_frame_drawn_before_its_callback(dash):
    """viser sets the dropdown's value, then calls back: a frame drawn in between must not put
    the old vehicle back (a CI run lost the pick of quad1 that way, under load)."""
    d, runtimes = dash
    d._clients[3] = _Client(FakeClient(), operator=True, vehicle="quad1")
    rt = runtimes["quad1"]
    t = 0.0
    while rt.latest.get()[1] is None:  # its first snapshot (the runtime's own schedule)
        t += rt.packet_s
        rt.step(t)
    # a frame of quad1 drawn between the value applied and the callback
    browser_pick(d, "quad2", client_id=3, between=lambda: d._update(rt.latest.get()[1]))
    assert d.fleet.selected == "quad2" and d.vehicle_dd.value == "quad2"


def test_vehicles_with_different_sensors_are_refused():
    a = SimpleNamespace(camera=SimpleNamespace(width=346, height=260))
    b = SimpleNamespace(camera=SimpleNamespace(width=640, height=480))
    with pytest.raises(ValueError, match="sensors differ.*a 346×260, b 640×480"):
        Fleet({"a": Member(a), "b": Member(b)})
