"""The dashboard's front door: no foreign page at the controls (issue 19).

viser accepts a WebSocket whatever its ``Origin``, so any page open in the operator's browser —
another site, an ad, a page found by DNS rebinding — could open ``ws://127.0.0.1:8080`` and drive
the dashboard: launch, abort, pick lines (cross-site WebSocket hijacking). viser 1.1 has no hook
on the handshake, so the port the operator opens is this door, not viser:

- **Every request is checked before viser sees it.** A request whose ``Origin`` (browsers send it
  with every WebSocket handshake) is not the page's own ``Host`` is refused with 403, and so is a
  ``Host`` that is neither an IP address, ``localhost`` nor a name the operator allowed: DNS
  rebinding reaches us under the attacker's name. A client without an ``Origin`` is not a
  browser page (curl, a script): it is let through, and off loopback the operator token still
  decides who commands.
- **One request per connection.** A plain HTTP request is passed on with ``Connection: close``,
  so a kept-alive connection cannot carry an unchecked second request; a WebSocket handshake is
  checked, then the connection is spliced to viser both ways until either end closes.
- **viser is not reachable around the door by a browser.** It listens on loopback on one of the
  ports the Fetch standard lists as bad ports (6665–6669, …), to which every browser refuses to
  connect, so a page cannot scan for it. A local process can reach it, as it can reach the door
  with any header it likes: on one computer, the operator's account is the boundary.

The door runs its own asyncio loop on a daemon thread; a slow or broken client costs one task.
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import socket
import threading
from urllib.parse import urlsplit

__all__ = ["BROWSER_BLOCKED_PORTS", "FrontDoor", "blocked_port", "check_request", "is_ip"]

BROWSER_BLOCKED_PORTS = (6665, 6666, 6667, 6668, 6669, 6679, 6697, 10080, 6566, 6000, 4190, 3659)
"""Unprivileged ports on the Fetch standard's bad-port list (https://fetch.spec.whatwg.org/#bad-port):
browsers refuse every fetch and WebSocket to them."""

_MAX_HEAD = 16 * 1024
_HEAD_TIMEOUT_S = 10.0
_CHUNK = 64 * 1024


def blocked_port() -> int:
    """A free loopback port that browsers refuse to connect to; OSError if none is free."""
    for port in BROWSER_BLOCKED_PORTS:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            # as the server will bind: closed connections' TIME_WAIT do not hold the port
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    raise OSError(
        "no browser-blocked loopback port is free for the dashboard's viser server "
        f"(tried {', '.join(map(str, BROWSER_BLOCKED_PORTS))})"
    )


def _split_host(value: str) -> tuple[str, int | None]:
    """``host[:port]`` (``[v6]:port`` too) → (lower-case host, port or None)."""
    value = value.strip().lower()
    if value.startswith("["):
        host, _, rest = value[1:].partition("]")
        port = rest[1:] if rest.startswith(":") else ""
    else:
        host, _, port = value.partition(":") if value.count(":") == 1 else (value, "", "")
    return host, (int(port) if port.isdigit() else None)


def is_ip(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True


def check_request(headers: dict[str, str], allowed_hosts: frozenset[str]) -> str:
    """Why a request with these (lower-case named) headers is refused, or "" if it may pass."""
    host_value = headers.get("host", "")
    if not host_value:
        return "no Host header"
    host, port = _split_host(host_value)
    if not (is_ip(host) or host == "localhost" or host in allowed_hosts):
        return (
            f"Host {host_value!r} is not this computer's address (DNS rebinding?); allow a name "
            "with --allow-host"
        )
    origin = headers.get("origin")
    if origin is None:
        return ""  # not a page in a browser (which always sends Origin on a WebSocket)
    o = urlsplit(origin.strip().lower())
    o_port = o.port if o.port is not None else {"http": 80, "https": 443}.get(o.scheme)
    if o.scheme not in ("http", "https") or (o.hostname, o_port) != (host, port or 80):
        return f"a page from Origin {origin!r} may not use the dashboard served as {host_value!r}"
    return ""


def _parse_head(head: bytes) -> tuple[list[bytes], dict[str, str]]:
    lines = head.split(b"\r\n")
    headers = {}
    for line in lines[1:]:
        name, sep, value = line.partition(b":")
        if sep:
            headers[name.strip().lower().decode("latin-1")] = value.strip().decode("latin-1")
    return lines, headers


def _one_request(lines: list[bytes]) -> bytes:
    """The request head with ``Connection: close`` (no second request on this connection)."""
    kept = [ln for ln in lines if not ln.lower().startswith((b"connection:", b"keep-alive:"))]
    return b"\r\n".join([*kept[:-2], b"Connection: close", b"", b""])


class FrontDoor:
    """Listens on ``host:port`` and passes checked requests to viser on ``upstream_port``."""

    def __init__(
        self, host: str, port: int, upstream_port: int, *, allowed_hosts: tuple[str, ...] = ()
    ) -> None:
        self.host, self.upstream_port = host, upstream_port
        self.allowed_hosts = frozenset(h.lower() for h in allowed_hosts)
        self.refused: list[str] = []
        """Why each refused request was refused (newest last, at most 100)."""
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._server: asyncio.base_events.Server | None = None
        self._thread = threading.Thread(
            target=self._run, args=(port,), name="dashboard-door", daemon=True
        )
        self._thread.start()
        self._ready.wait()
        if self._error is not None:
            raise OSError(f"dashboard: cannot listen on {host}:{port}: {self._error}")
        self.port = self._server.sockets[0].getsockname()[1]

    def _run(self, port: int) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._server = self._loop.run_until_complete(
                asyncio.start_server(
                    self._handle, self.host, port, reuse_address=True, limit=_MAX_HEAD
                )
            )
        except OSError as exc:
            self._error = exc
            self._ready.set()
            return
        self._ready.set()
        self._loop.run_forever()

    def close(self) -> None:
        if self._server is None:
            return

        async def shut() -> None:
            self._server.close()
            for task in asyncio.all_tasks():
                if task is not asyncio.current_task():
                    task.cancel()

        with contextlib.suppress(RuntimeError):
            asyncio.run_coroutine_threadsafe(shut(), self._loop).result(5)
            self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(5)

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), _HEAD_TIMEOUT_S)
        except (asyncio.LimitOverrunError, ValueError):
            await self._refuse(writer, 431, f"request head over {_MAX_HEAD} bytes")
            return
        except (asyncio.IncompleteReadError, TimeoutError, OSError):
            writer.close()
            return
        lines, headers = _parse_head(head)
        if why := check_request(headers, self.allowed_hosts):
            await self._refuse(writer, 403, why)
            return
        upgrade = headers.get("upgrade", "").lower() == "websocket"
        try:
            up_reader, up_writer = await asyncio.open_connection("127.0.0.1", self.upstream_port)
        except OSError:
            await self._refuse(writer, 502, "the dashboard's server is not running")
            return
        up_writer.write(head if upgrade else _one_request(lines))
        await asyncio.gather(
            self._pipe(reader, up_writer), self._pipe(up_reader, writer), return_exceptions=True
        )

    async def _refuse(self, writer: asyncio.StreamWriter, code: int, why: str) -> None:
        self.refused = [*self.refused[-99:], why]
        body = f"refused by the evtau ground station: {why}\n".encode()
        reason = {403: "Forbidden", 431: "Request Header Fields Too Large"}.get(code, "Bad Gateway")
        writer.write(
            f"HTTP/1.1 {code} {reason}\r\nContent-Type: text/plain; charset=utf-8\r\n"
            f"Content-Length: {len(body)}\r\nConnection: close\r\n\r\n".encode()
            + body
        )
        with contextlib.suppress(OSError):
            await writer.drain()
        writer.close()

    @staticmethod
    async def _pipe(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            while data := await reader.read(_CHUNK):
                writer.write(data)
                await writer.drain()
        except (OSError, asyncio.CancelledError):
            pass
        finally:
            with contextlib.suppress(OSError, RuntimeError):
                writer.close()
