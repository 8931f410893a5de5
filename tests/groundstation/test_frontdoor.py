"""The dashboard's front door (groundstation/dashboard/frontdoor.py): a page from another site,
or reached by DNS rebinding, cannot open the dashboard's WebSocket; its own page can."""

from __future__ import annotations

import socket

import pytest
import viser
import zstandard
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from groundstation.dashboard.frontdoor import (
    BROWSER_BLOCKED_PORTS,
    FrontDoor,
    blocked_port,
    check_request,
)

ALLOWED = frozenset({"groundstation.local"})
VISER = [f"viser-v{viser.__version__}"]
"""The subprotocol viser's client asks for (viser refuses others)."""


@pytest.mark.parametrize(
    "headers, refused",
    [
        ({"host": "127.0.0.1:8080", "origin": "http://127.0.0.1:8080"}, ""),
        ({"host": "localhost:8080", "origin": "http://localhost:8080"}, ""),
        ({"host": "[::1]:8080", "origin": "http://[::1]:8080"}, ""),
        ({"host": "192.168.1.5:8080", "origin": "http://192.168.1.5:8080"}, ""),
        ({"host": "groundstation.local:8080", "origin": "http://groundstation.local:8080"}, ""),
        ({"host": "127.0.0.1"}, ""),  # no Origin: not a browser page (curl, a script)
        (
            {"host": "127.0.0.1:8080", "origin": "http://evil.example"},
            "Origin 'http://evil.example'",
        ),
        ({"host": "127.0.0.1:8080", "origin": "http://127.0.0.1:9999"}, "Origin"),
        ({"host": "127.0.0.1:8080", "origin": "null"}, "Origin 'null'"),
        ({"host": "127.0.0.1:8080", "origin": "file://"}, "Origin"),
        ({"host": "evil.example:8080", "origin": "http://evil.example:8080"}, "DNS rebinding"),
        ({"origin": "http://127.0.0.1:8080"}, "no Host"),
    ],
)
def test_requests_are_checked_for_a_foreign_origin_or_host(headers, refused):
    why = check_request(headers, ALLOWED)
    assert (refused in why and why) if refused else why == "", why


@pytest.fixture
def door():
    server = viser.ViserServer(host="127.0.0.1", port=blocked_port())
    server.gui.add_button("Launch")  # what a hijacking page would see, and press
    d = FrontDoor("127.0.0.1", 0, server.get_port())
    yield d
    d.close()
    server.stop()


def test_a_foreign_page_cannot_open_the_websocket_and_the_own_page_can(door):
    url = f"ws://127.0.0.1:{door.port}"
    with pytest.raises(InvalidStatus) as e:
        connect(url, origin="http://evil.example", subprotocols=VISER, open_timeout=10)
    assert e.value.response.status_code == 403
    assert b"may not use the dashboard" in e.value.response.body
    with pytest.raises(InvalidStatus) as e:  # DNS rebinding: our address under a foreign name
        connect(
            url,
            origin=f"http://evil.example:{door.port}",
            subprotocols=VISER,
            open_timeout=10,
            additional_headers={"Host": f"evil.example:{door.port}"},
        )
    assert e.value.response.status_code == 403
    assert len(door.refused) == 2, door.refused
    # the dashboard's own page: handshake through the door, and viser's GUI arrives
    with connect(
        url, origin=f"http://127.0.0.1:{door.port}", subprotocols=VISER, open_timeout=10
    ) as ws:
        got = b""
        while b"Launch" not in got:  # the GUI's messages arrive (zstd frames), up to the button
            msg = ws.recv(timeout=10)
            frame = msg[msg.find(b"\x28\xb5\x2f\xfd") :]
            got += zstandard.ZstdDecompressor().decompressobj().decompress(frame)


def test_plain_http_passes_one_request_per_connection(door):
    with socket.create_connection(("127.0.0.1", door.port), timeout=10) as s:
        s.sendall(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: keep-alive\r\n\r\n")
        data = b""
        while chunk := s.recv(65536):  # the door closes after the one response
            data += chunk
    assert data.startswith(b"HTTP/1.1 200"), data[:200]
    assert b"<html" in data.lower()


def test_a_huge_or_silent_request_head_never_holds_the_door(door):
    with socket.create_connection(("127.0.0.1", door.port), timeout=10) as s:
        s.sendall(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nX: " + b"a" * 40_000 + b"\r\n\r\n")
        assert s.recv(4096).startswith(b"HTTP/1.1 431")
    silent = socket.create_connection(("127.0.0.1", door.port), timeout=10)
    try:  # one client that says nothing does not stop the next
        with connect(f"ws://127.0.0.1:{door.port}", subprotocols=VISER, open_timeout=10) as ws:
            assert ws.recv(timeout=10)
    finally:
        silent.close()


def test_viser_listens_where_browsers_refuse_to_connect():
    port = blocked_port()
    assert port in BROWSER_BLOCKED_PORTS
