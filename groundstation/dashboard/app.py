"""The browser dashboard on viser: reads runtime snapshots, sends operator intents.

It never sits in the control path: a thread of its own reads the newest :class:`Snapshot` at
~30 Hz and updates the scene; buttons call :class:`~groundstation.runtime.Runtime` intents, which
the loop thread executes between packets.

Access: viser has no authentication. When the server is bound to anything but loopback, an
operator token is required to command (entered in the "Operator" field of each browser, checked on
the server for every intent); other browsers are read-only viewers.
"""

from __future__ import annotations

import collections
import contextlib
import hmac
import html
import io
import secrets
import socket
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import viser
import viser.uplot

from evtau.config import ConfigError
from groundstation.dashboard.fleet import Fleet, Member, fleet_markdown
from groundstation.dashboard.frontdoor import FrontDoor, blocked_port, is_ip
from groundstation.dashboard.overlay import (
    PICKED,
    clip_line,
    display_table,
    draw_event_view,
    event_counts,
)
from groundstation.dashboard.picking import PICK_RADIUS_PX, Screen, pick_line
from groundstation.dashboard.scene3d import Scene3D
from groundstation.maneuver import stale_state
from groundstation.runtime import Runtime, is_live
from groundstation.snapshots import Snapshot

__all__ = ["Dashboard", "GuidanceField", "is_loopback", "validate_guidance_text"]

GUIDANCE_FIELDS = {
    "Tg_s": ("Tg [s]", "maneuver duration"),
    "k": ("k", "intrinsic-tau constant, (0, 0.5]"),
    "kappa": ("κ", "tau coupling, > 0"),
    "K": ("K [1/s]", "IBVS gain, > 0"),
}


NEXT_STEP = {
    "idle": "next: Goal → Track pattern lines (or pick lines on the image), then Set goal",
    "ready": "next: Launch",
    "running": "Abort (space) stops the vehicle and holds",
    "settling": "Abort (space) stops the vehicle and holds",
    "done": "holding at the goal (on the lines while the line hold lasts: Abort or Hold hands "
    "over to the vehicle's Hold); next: Set goal for another maneuver, or Land",
    "aborted": "the vehicle holds; next: Track pattern lines, Set goal, Launch again — or Land",
}
"""What the operator can do next, under the state line (issue 19: after an abort nothing said)."""


def _open_door(host: str, port: int, upstream: int, allowed: tuple[str, ...]) -> FrontDoor:
    """The front door on ``port``, or (taken) on the next free one of the 100 after it, as
    viser itself would; port 0: any free port."""
    last: OSError | None = None
    for p in [0] if port == 0 else range(port, port + 100):
        try:
            return FrontDoor(host, p, upstream, allowed_hosts=allowed)
        except OSError as exc:
            last = exc
    raise OSError(f"{last} (and the 99 ports after {port})")


def is_loopback(host: str) -> bool:
    return host in ("127.0.0.1", "localhost", "::1") or host.startswith("127.")


_GREEN, _AMBER, _RED = "#2b8a3e", "#e67700", "#c92a2a"


def _word(text: str, colour: str) -> str:
    """A status word in colour (viser's markdown renders inline HTML): readable without an emoji
    font, which Debian's chromium lacks (issue 19: ✅ ❌ rendered as empty boxes)."""
    return f'<b style="color:{colour}">{text}</b>'


@dataclass
class GuidanceField:
    key: str
    handle: Any
    error: str = ""


def validate_guidance_text(runtime: Runtime, texts: dict[str, str]) -> dict[str, float]:
    """Parse and validate the guidance fields; raises ConfigError naming the field and the reason."""
    values: dict[str, float] = {}
    for key, text in texts.items():
        label = GUIDANCE_FIELDS[key][0]
        try:
            values[key] = float(text)
        except ValueError:
            raise ConfigError(f"{label}: {text!r} is not a number") from None
    from dataclasses import replace

    try:
        replace(runtime.guidance, **values)
    except ConfigError as exc:
        key = str(exc).split(" ", 1)[0]
        label = GUIDANCE_FIELDS.get(key, (key,))[0]
        raise ConfigError(f"{label}: {str(exc).split(' ', 1)[1]}") from None
    return values


@dataclass
class _Client:
    """Per-browser controls and whether the browser may command."""

    client: viser.ClientHandle
    operator: bool
    handles: dict[str, Any] = field(default_factory=dict)
    fields: dict[str, GuidanceField] = field(default_factory=dict)
    last_state: str = ""
    ready: bool = False
    """True once its controls are built (the update loop skips a browser still connecting)."""
    pick_note: str = ""
    """Why *Track picked lines* was refused, shown under the pick count until the picks change."""
    pick_note_n: int = -1
    picked_px: list[np.ndarray] = field(default_factory=list)
    """This browser's picks (pixel-centred Hough lines): each operator picks on their own."""
    picks_drawn: tuple[tuple[float, ...], ...] = ()
    """The picks last drawn on this browser's event view (their values)."""
    picks_node: Any = None
    """The scene node (this browser's only) that draws them."""
    vehicle: str = ""
    """The vehicle this browser's controls are labelled for (Launch quad2): its commands are
    refused while that is not the selected one, and its Abort goes to it."""


class Dashboard:
    """The viser application over one :class:`Runtime`, or over a :class:`Fleet` of vehicles
    (one selected at a time: its view, and every command, see :mod:`groundstation.dashboard.fleet`).
    """

    def __init__(
        self,
        runtime: Runtime | None,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        token: str | None = None,
        patterns: list[str] | None = None,
        choose_pattern: Callable[[str], Future] | None = None,
        world: dict[str, Any] | None = None,
        fps: float = 30.0,
        allow_hosts: tuple[str, ...] = (),
        fleet: Fleet | None = None,
    ) -> None:
        if fleet is None:
            fleet = Fleet({"": Member(runtime, patterns or [], choose_pattern, world or {})})
        self.fleet = fleet
        self._selection = 0  # bumped at every change of the selected vehicle
        runtime = fleet.runtime
        self.host, self.port = host, port
        self.require_token = not is_loopback(host)
        self.token = token or (secrets.token_urlsafe(12) if self.require_token else None)
        self.fps = fps
        cam = runtime.camera
        self.screen = Screen(
            center=np.array([0.0, 7.0, -2.0]),
            R_world_screen=np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]]).T,
            width_m=cam.width / 100.0,
            height_m=cam.height / 100.0,
            width_px=cam.width,
            height_px=cam.height,
        )
        # viser behind the front door (frontdoor.py): on loopback, on a port browsers refuse
        try:
            inner = blocked_port()
        except OSError as exc:
            inner = 0
            runtime.log.add("warning", f"{exc}: a page could reach it around the Origin check")
        with contextlib.redirect_stdout(io.StringIO()):  # viser's banner: the inner port
            self.server = viser.ViserServer(
                host="127.0.0.1", port=inner, label="evtau ground station", verbose=False
            )
        allowed = {socket.gethostname().lower(), f"{socket.gethostname().lower()}.local"}
        allowed |= {h.lower() for h in allow_hosts}
        if not is_ip(host):
            allowed.add(host.lower())
        self.door = _open_door(host, port, self.server.get_port(), tuple(sorted(allowed)))
        self.server.scene.set_up_direction("-z")
        self.window_mode = "count"
        self.window_value = 2000
        self.denoise = False
        self._clients: dict[int, _Client] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.frames_sent = 0
        self.frame_times: collections.deque[float] = collections.deque(maxlen=1024)
        """``time.monotonic()`` of each event image sent, newest last (see :meth:`delivered_fps`)."""
        self.last_pick: dict[str, Any] = {}
        self._build_shared()
        self.scene3d = Scene3D(self.server, runtime, fleet.member.world)
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(lambda c: self._clients.pop(c.client_id, None))
        self._thread = threading.Thread(target=self._loop, name="evtau-dashboard", daemon=True)

    # ------------------------------------------------------------------ the selected vehicle
    @property
    def runtime(self):
        """The selected vehicle's runtime: the one shown and commanded."""
        return self.fleet.runtime

    @property
    def patterns(self) -> list[str]:
        return self.fleet.member.patterns

    @property
    def choose_pattern(self) -> Callable[[str], Future] | None:
        return self.fleet.member.choose_pattern

    def select_vehicle(self, name: str) -> None:
        """Show and command ``name`` (ValueError if unknown): the view, plots and messages
        start over with its own, and every browser's controls are relabelled for it."""
        with self._lock:  # not while a frame of the previous vehicle is being drawn
            if not self.fleet.select(name):
                return
            self._selection += 1
            rt = self.runtime
            if self.fleet_md is not None and self.vehicle_dd.value != name:
                self.vehicle_dd.value = name  # not from the draw loop: it would race a pick
            self._messages_seen = 0  # the new vehicle's last messages are shown
            self._log = [f"[info] now showing and commanding {name}"]
            self.log_md.content = ""
            self._plot_keys = set()
            x = np.zeros(2)
            for plot in (self.rho_plot, self.theta_plot):
                plot.data = (x, x)
            self.gap_md.content = ""
            self._last_state_text = ""
            self.scene3d.runtime = rt
            self.scene3d.set_pattern(
                self.fleet.member.world.get("segments"), self.fleet.member.world.get("colors")
            )
            self._view_changed()
            for c in list(self._clients.values()):
                c.picked_px.clear()
                c.pick_note = ""
                if (dd := c.handles.get("pattern_dd")) is not None and self.patterns:
                    dd.options = tuple(self.patterns)
                for key, f in c.fields.items():
                    f.handle.value = f"{getattr(rt.guidance, key):g}"

    def _labelled_runtime(self, c: _Client):
        """The runtime of the vehicle ``c``'s controls are labelled for (Abort goes there)."""
        member = self.fleet.members.get(c.vehicle)
        return member.runtime if member is not None else self.runtime

    # ------------------------------------------------------------------ lifecycle
    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "::") else self.host
        return f"http://{host}:{self.door.port}"

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        self.door.close()
        self.server.stop()

    # ------------------------------------------------------------------ shared view
    def _view_changed(self) -> None:
        """An onboard loop (groundstation/link) draws the event image's window itself: tell it."""
        if (set_view := getattr(self.runtime, "set_view", None)) is not None:
            set_view(self.window_mode, self.window_value)

    def _build_shared(self) -> None:
        s = self.server
        cam = self.runtime.camera
        blank = draw_event_view(None, cx=cam.cx, cy=cam.cy, width=cam.width, height=cam.height)
        self.event_node = s.scene.add_image(
            "/event_view",
            blank,
            render_width=self.screen.width_m,
            render_height=self.screen.height_m,
            format="jpeg",
            jpeg_quality=85,
            position=self.screen.center,
            wxyz=viser.transforms.SO3.from_matrix(self.screen.R_world_screen).wxyz,
            cast_shadow=False,
            receive_shadow=False,
        )
        self.event_node.on_click(self._on_image_click)
        self.status_md = s.gui.add_markdown("**evtau** — starting…", order=0)
        self.fleet_md = None
        if len(self.fleet.names) > 1:
            with s.gui.add_folder("Vehicles", order=3):
                self.fleet_md = s.gui.add_markdown(fleet_markdown(self.fleet))
                self.vehicle_dd = s.gui.add_dropdown(
                    "Command", tuple(self.fleet.names), initial_value=self.fleet.selected
                )

            @self.vehicle_dd.on_update
            def _(ev) -> None:
                name = self.vehicle_dd.value
                if name == self.fleet.selected:
                    return
                c = self._clients.get(ev.client_id) if ev.client_id is not None else None
                if c is None or not self._guard(c, any_vehicle=True):
                    self.vehicle_dd.value = self.fleet.selected  # viewers do not choose
                    return
                self.select_vehicle(name)

        with s.gui.add_folder("Event view", order=5, expand_by_default=False):
            self.window_dd = s.gui.add_dropdown("Window", ("count", "time"), initial_value="count")
            self.window_num = s.gui.add_number("Events / ms", 2000, min=1, max=30000, step=1)
            self.denoise_cb = s.gui.add_checkbox("Noise filter", False)

        @self.window_dd.on_update
        def _(_) -> None:
            self.window_mode = self.window_dd.value
            self.window_num.value = 2000 if self.window_mode == "count" else 10
            self._view_changed()

        @self.window_num.on_update
        def _(_) -> None:
            self.window_value = int(self.window_num.value)
            self._view_changed()

        @self.denoise_cb.on_update
        def _(_) -> None:
            self.denoise = bool(self.denoise_cb.value)

        self.checks_md = s.gui.add_markdown("", order=35)
        self.vehicle_md = s.gui.add_markdown("", order=45)
        self.gap_md = s.gui.add_markdown("", order=49)
        x = np.zeros(2)
        # seconds since launch, not dates (uPlot's x scale is a time scale by default), and a
        # legend without live values so that it stays on one or two lines
        plot_style = {
            "scales": {"x": {"time": False}},
            "axes": ({"label": "s since launch"}, {}),
            "legend": {"live": False},
            "aspect": 1.6,
        }
        self.rho_plot = s.gui.add_uplot(
            (x, x),
            ({"label": "t [s]"}, {"label": "—"}),
            title="ρ gaps (normalized)",
            order=50,
            **plot_style,
        )
        self.theta_plot = s.gui.add_uplot(
            (x, x),
            ({"label": "t [s]"}, {"label": "—"}),
            title="θ gaps [deg]",
            order=51,
            **plot_style,
        )
        self.log_md = s.gui.add_markdown("", order=60)
        self._log: list[str] = []
        self.refusals: collections.Counter[str] = collections.Counter()  # per control, ever
        self._messages_seen = 0
        self._last_text = 0.0
        self._last_state_text = ""
        self._plot_keys: set[tuple[int, int, int]] = set()

    # ------------------------------------------------------------------ per-client controls
    def _on_connect(self, client: viser.ClientHandle) -> None:
        c = _Client(client, operator=not self.require_token, vehicle=self.fleet.selected)
        self._clients[client.client_id] = c
        g = client.gui
        pos, look, up = self.screen.viewer_pose(np.radians(50.0))
        client.camera.up_direction = tuple(up)
        client.camera.position = tuple(pos)
        client.camera.look_at = tuple(look)
        if self.require_token:
            with g.add_folder("Operator", order=10):
                tok = g.add_text(
                    "Operator token", "", hint="printed by the ground station at start"
                )
                info = g.add_markdown("*viewer: read-only*")

            @tok.on_update
            def _(_) -> None:
                ok = hmac.compare_digest(tok.value.strip(), self.token or "")
                c.operator = ok
                info.content = (
                    "**operator**: commands enabled" if ok else "*viewer: read-only (wrong token)*"
                )
                self._set_enabled(c)

        with g.add_folder("View", order=12):
            bg = g.add_button_group("Camera", ("Event image", "3-D scene"))

            @bg.on_click
            def _(ev) -> None:
                if ev.target.value == "Event image":
                    p, la, u = self.screen.viewer_pose(client.camera.fov)
                else:
                    p, la, u = np.array([-3.5, -3.5, -4.0]), np.zeros(3), np.array([0.0, 0.0, -1.0])
                client.camera.up_direction = tuple(u)
                client.camera.position = tuple(p)
                client.camera.look_at = tuple(la)

        with g.add_folder("Goal", order=20):
            if self.patterns:
                pat = g.add_dropdown(
                    "Pattern", tuple(self.patterns), initial_value=self.patterns[0]
                )
                use_pat = g.add_button("Track pattern lines", icon=viser.Icon.GRID_DOTS)
                c.handles["use_pattern"] = use_pat
                c.handles["pattern_dd"] = pat

                @use_pat.on_click
                def _(_) -> None:
                    if self._guard(c) and self.choose_pattern is not None:
                        self._report(c, self.choose_pattern(pat.value), f"pattern {pat.value}")

            pick = g.add_checkbox(
                "Pick lines on the image", False, hint="click a line in the event image"
            )
            picked = g.add_markdown("picked: none")
            use_pick = g.add_button("Track picked lines")
            undo_pick = g.add_button("Remove last picked")
            clear_pick = g.add_button("Clear picked")
            c.handles.update(
                pick=pick,
                picked_md=picked,
                use_pick=use_pick,
                clear_pick=clear_pick,
                undo_pick=undo_pick,
            )

            @undo_pick.on_click
            def _(_) -> None:
                if self._guard(c) and c.picked_px:
                    c.picked_px.pop()

            @use_pick.on_click
            def _(_) -> None:
                if not self._guard(c):
                    return
                try:
                    fut = self.runtime.set_reference_from_picked(list(c.picked_px))
                except ValueError as exc:  # refused before it reached the loop: say so here
                    c.pick_note, c.pick_note_n = f"refused: {exc}", len(c.picked_px)
                    fut = Future()
                    fut.set_exception(exc)
                else:
                    c.pick_note = ""
                    taken = list(c.picked_px)

                    def tracked(f: Future) -> None:
                        # tracked now, drawn as tracked lines: the picks are done (issue 19:
                        # they stayed drawn over the tracked lines and after the flight)
                        same = len(c.picked_px) == len(taken) and all(
                            a is b for a, b in zip(c.picked_px, taken, strict=True)
                        )
                        if f.exception() is None and same:  # unless picked anew meanwhile
                            c.picked_px.clear()

                    fut.add_done_callback(tracked)
                self._report(c, fut, "picked lines")

            @clear_pick.on_click
            def _(_) -> None:
                if self._guard(c):
                    c.picked_px.clear()

            mode = g.add_dropdown(
                "Goal pose", ("above pattern", "relative to now"), initial_value="above pattern"
            )
            goal_xyz = g.add_vector3("Offset F/R/D [m]", (0.0, 0.0, -1.0), step=0.05)
            goal_yaw = g.add_number("Goal yaw [deg]", 0.0, step=1.0)
            set_goal = g.add_button("Set goal", icon=viser.Icon.TARGET)
            goal_note = g.add_markdown("")
            c.handles.update(set_goal=set_goal)
            mode_hint = g.add_markdown(
                "*above pattern: D is the height above the pattern (negative up)*"
            )

            @mode.on_update
            def _(_) -> None:
                if mode.value == "above pattern":
                    goal_xyz.value = (0.0, 0.0, -1.0)
                    mode_hint.content = (
                        "*above pattern: D is the height above the pattern (negative up)*"
                    )
                else:
                    goal_xyz.value = (0.0, 0.0, 1.5)
                    mode_hint.content = "*relative: forward/right/down from the current pose*"

            @set_goal.on_click
            def _(_) -> None:
                if self._guard(c):
                    fut = self.runtime.set_goal_spec(
                        mode.value, np.array(goal_xyz.value), np.radians(goal_yaw.value)
                    )
                    self._report(c, fut, "goal", note=goal_note)

        # Launch and Abort right under the state line, above the fold whatever is expanded
        # below (issue 19: at 1400x900 they were under the gap plots' folder)
        launch = g.add_button(
            "Launch", color="green", icon=viser.Icon.ROCKET, disabled=True, order=1
        )
        abort = g.add_button("Abort (space)", color="red", icon=viser.Icon.HAND_STOP, order=2)
        with g.add_folder("Maneuver", order=30):
            for key, (label, hint) in GUIDANCE_FIELDS.items():
                h = g.add_text(label, f"{getattr(self.runtime.guidance, key):g}", hint=hint)
                c.fields[key] = GuidanceField(key, h)
            err = g.add_markdown("")
            apply = g.add_button("Apply parameters")
            c.handles.update(err_md=err, apply=apply, launch=launch, abort=abort)

            def validate(_=None) -> dict[str, float] | None:
                try:
                    values = validate_guidance_text(
                        self.runtime, {k: f.handle.value for k, f in c.fields.items()}
                    )
                except ConfigError as exc:
                    err.content = f"<span style='color:#c00'>refused — {exc}</span>"
                    c.handles["apply"].disabled = True
                    return None
                err.content = ""
                c.handles["apply"].disabled = not c.operator
                return values

            for f in c.fields.values():
                f.handle.on_update(validate)

            @apply.on_click
            def _(_) -> None:
                values = validate()
                if values is not None and self._guard(c):
                    try:
                        self._report(c, self.runtime.set_guidance(**values), "parameters")
                    except ConfigError as exc:
                        err.content = f"<span style='color:#c00'>refused — {exc}</span>"

            @launch.on_click
            def _(_) -> None:
                if self._guard(c):
                    self._report(c, self.runtime.launch(), "launch")

            @abort.on_click
            def _(_) -> None:
                if self._guard(c, any_vehicle=True):
                    self._labelled_runtime(c).abort("operator abort")

            cmd = g.add_command(
                "Abort maneuver", hotkey="space", description="zero velocity, then hold"
            )

            @cmd.on_trigger
            def _(_) -> None:
                if self._guard(c, any_vehicle=True):
                    self._labelled_runtime(c).abort("operator abort (key)")

        with g.add_folder("Recording", order=35, expand_by_default=False):
            rec_path = g.add_text(
                "File (.h5)",
                time.strftime("recordings/flight-%Y%m%d-%H%M%S.h5"),
                hint="events, loop steps, tracked lines, gaps and messages; "
                "replay with `evtau track FILE`",
            )
            rec_start = g.add_button("Start recording", icon=viser.Icon.PLAYER_RECORD)
            rec_stop = g.add_button("Stop recording", icon=viser.Icon.PLAYER_STOP)
            c.handles.update(rec_start=rec_start, rec_stop=rec_stop)

            @rec_start.on_click
            def _(_) -> None:
                if self._guard(c):
                    self._report(
                        c, self.runtime.start_recording(rec_path.value.strip()), "recording"
                    )

            @rec_stop.on_click
            def _(_) -> None:
                if self._guard(c):
                    self._report(c, self.runtime.stop_recording(), "stop recording")
                    rec_path.value = time.strftime("recordings/flight-%Y%m%d-%H%M%S.h5")

        with g.add_folder("Vehicle", order=40):
            arm = g.add_button("Arm")
            alt = g.add_number("Takeoff altitude [m]", 2.5, min=0.5, max=20.0, step=0.1)
            takeoff = g.add_button("Take off")
            hold = g.add_button("Hold")
            land = g.add_button("Land")
            kill = g.add_button("Kill motors…", color="red")
            c.handles.update(arm=arm, takeoff=takeoff, hold=hold, land=land, kill=kill)

            @arm.on_click
            def _(_) -> None:
                if self._guard(c):
                    self._report(c, self.runtime.vehicle_action("arm"), "arm")

            @takeoff.on_click
            def _(_) -> None:
                if self._guard(c):
                    self._report(
                        c, self.runtime.vehicle_action("takeoff", float(alt.value)), "takeoff"
                    )

            @hold.on_click
            def _(_) -> None:
                if self._guard(c, any_vehicle=True):
                    self._labelled_runtime(c).abort("operator hold")

            @land.on_click
            def _(_) -> None:
                if self._guard(c):
                    self._report(c, self.runtime.vehicle_action("land"), "land")

            @kill.on_click
            def _(_) -> None:
                if not self._guard(c):
                    return
                with client.gui.add_modal("Kill motors?") as modal:
                    client.gui.add_markdown("The motors stop **at once**; the vehicle falls.")
                    yes = client.gui.add_button("Kill", color="red")
                    no = client.gui.add_button("Cancel")

                    @yes.on_click
                    def _(_) -> None:
                        if self._guard(c):
                            self._report(c, self.runtime.vehicle_action("kill"), "kill")
                        modal.close()

                    @no.on_click
                    def _(_) -> None:
                        modal.close()

        self._set_enabled(c)
        c.ready = True

    def _set_enabled(self, c: _Client) -> None:
        for name, h in c.handles.items():
            if name in ("picked_md", "err_md", "launch", "abort"):
                continue
            h.disabled = not c.operator
        c.handles["abort"].disabled = not c.operator
        c.last_state = ""  # re-evaluate launch on the next frame

    def _guard(self, c: _Client, *, any_vehicle: bool = False) -> bool:
        """Server-side check that this browser may command (the UI state is not trusted), and,
        unless ``any_vehicle``, that its controls are labelled for the selected vehicle (another
        browser may have just changed it)."""
        if not c.operator:
            c.client.add_notification(
                "Read-only",
                "enter the operator token to command",
                color="red",
                auto_close_seconds=4.0,
            )
            return False
        if not any_vehicle and c.vehicle != self.fleet.selected:
            c.client.add_notification(
                "Vehicle changed",
                f"the dashboard now commands {self.fleet.selected}, not {c.vehicle}: "
                "check the controls and press again",
                color="red",
                auto_close_seconds=6.0,
            )
            return False
        return True

    def _report(self, c: _Client, fut: Future, what: str, note=None) -> None:
        """Tell the operator how a request ended: a refusal as a notification, in Messages
        and, with ``note`` (a markdown handle next to the control), there until the next try."""

        def done(f: Future) -> None:
            exc = f.exception()
            if note is not None:
                note.content = (
                    f"<span style='color:{_RED}'>refused: {html.escape(str(exc))}</span>"
                    if exc is not None
                    else ""
                )
            if exc is not None:
                c.client.add_notification(
                    f"{what} refused", str(exc), color="red", auto_close_seconds=8.0
                )
                self._log.append(f"[error] {what}: {exc}")
                self.refusals[what] += 1
            else:
                res = f.result()
                if isinstance(res, Future):  # a vehicle action: report its own outcome
                    self._report(c, res, what)

        fut.add_done_callback(done)

    def _on_image_click(self, ev) -> None:
        c = self._clients.get(ev.client_id)
        uv = self.screen.pixel_from_ray(np.array(ev.ray_origin), np.array(ev.ray_direction))
        # what the last click saw and did (the e2e tests read it): uv, the events it looked at,
        # the line it picked (None if none) and done once handled
        self.last_pick = {"uv": uv, "client": ev.client_id, "line": None, "done": False}
        try:
            self._pick_at(c, uv)
        finally:
            self.last_pick["done"] = True

    def _pick_at(self, c: _Client | None, uv: np.ndarray | None) -> None:
        if uv is None or c is None or not c.handles.get("pick") or not c.handles["pick"].value:
            return
        if not self._guard(c):
            return
        cands = self.runtime.detect_candidates()
        self.last_pick["candidates"] = cands
        cam = self.runtime.camera
        _, snap = self.runtime.latest.get()
        recent = snap.recent_events if snap is not None else self.runtime.recent_events()
        self.last_pick["events"] = recent
        line = pick_line(recent, cands, uv, cam, max_px=PICK_RADIUS_PX)
        if line is None:
            c.client.add_notification(
                "No line here",
                f"no line within {PICK_RADIUS_PX:g} px of ({uv[0]:.0f}, {uv[1]:.0f})",
                auto_close_seconds=3.0,
            )
            return
        if any(np.allclose(line, p) for p in c.picked_px):
            return
        c.picked_px.append(line.copy())
        self.last_pick["line"] = line.copy()

    # ------------------------------------------------------------------ update loop
    def _loop(self) -> None:
        # driven by the runtime's snapshots (30 Hz on a fixed schedule): each new one is drawn
        # as soon as it arrives, at most ``fps`` times a second
        period = 1.0 / self.fps
        seq = -1
        selection = self._selection
        last_plot = 0.0
        next_t = time.monotonic()
        while not self._stop.is_set():
            if selection != self._selection:  # another vehicle's snapshots: count anew
                selection, seq = self._selection, -1
            seq, snap = self.runtime.latest.wait_newer(seq, timeout=0.5)
            next_t += period
            if snap is not None:
                try:
                    with self._lock:
                        if selection == self._selection:  # (not a frame of the last vehicle)
                            self._update(snap)
                            now = time.monotonic()
                            if now - last_plot > 0.1:
                                last_plot = now
                                self._update_plots(snap)
                except Exception as exc:  # noqa: BLE001 - the view must not die on one bad frame
                    self._log.append(f"[error] dashboard: {exc!r}")
            delay = next_t - time.monotonic()
            if delay > 0.5 * period:  # well ahead of the cap: a burst of snapshots, slow down
                time.sleep(delay - 0.5 * period)
            elif delay < -0.5 * period:  # behind: do not burst to catch up
                next_t = time.monotonic()

    def delivered_fps(self, since: float | None = None) -> float:
        """Event images sent per second: frame intervals over the frames sent after ``since``
        (``time.monotonic()``; default the last second). Intervals, not a count over a window,
        which would be off by up to one frame (±6 % over half a second)."""
        t = np.array(self.frame_times)
        t = t[t >= (time.monotonic() - 1.0 if since is None else since)]
        return (len(t) - 1) / (t[-1] - t[0]) if len(t) > 2 else 0.0

    def event_counts(self, snap: Snapshot) -> np.ndarray:
        """(H, W, 2) OFF/ON counts of the chosen window of the snapshot's newest events."""
        cam = self.runtime.camera
        return event_counts(
            snap.recent_events,
            cam.width,
            cam.height,
            self.window_mode,
            self.window_value,
            display_table(cam),
        )

    def _update(self, snap: Snapshot) -> None:
        cam = self.runtime.camera
        img = draw_event_view(
            self.event_counts(snap),
            cx=cam.cx,
            cy=cam.cy,
            width=cam.width,
            height=cam.height,
            tracked=snap.lines.lines_px,
            healthy=snap.lines.healthy,
            goal=snap.goal_lines_px,
            denoise=self.denoise,
        )
        self.event_node.image = img
        self.frames_sent += 1
        self.frame_times.append(time.monotonic())
        self.scene3d.update(snap, img)
        now = time.monotonic()
        state = snap.maneuver_state
        shown_state = f"{state} {bool(snap.onboard_link)}"
        if now - self._last_text < 0.25 and shown_state == self._last_state_text:
            return  # text panels at 4 Hz (and at once on a state change): they are for reading
        self._last_text, self._last_state_text = now, shown_state
        r = snap.rates
        v = snap.vehicle
        tm = f" t = {snap.t_maneuver:.2f} s" if np.isfinite(snap.t_maneuver) else ""
        lost = (
            f"{_word('ONBOARD LINK LOST', _RED)} — {html.escape(snap.onboard_link)}; what "
            "follows is its last word\n\n"
            if snap.onboard_link
            else ""
        )
        self.status_md.content = (
            f"{lost}**{state.upper()}**{tm} — {snap.maneuver_reason}\n\n"
            f"*{NEXT_STEP.get(state, '')}*\n\n"
            f"events {r.events_hz / 1e3:.0f} k/s · tracker {r.estimates_hz:.0f} Hz · "
            f"commands {r.commands_hz:.0f} Hz · loop {r.loop_hz:.0f} Hz · "
            f"display {self.delivered_fps():.0f} fps · "
            + (  # a live loop keeps the clock by construction: how old its events are counts
                f"events {r.lag_ms:.0f} ms old at the command"
                if self.runtime.paced and is_live(self.runtime.source)
                else f"×{r.realtime_factor:.2f} real time"
            )
            + (f"\n\nREC {rec.status}" if (rec := self.runtime.recorder) is not None else "")
        )
        checks = "**Preflight**\n\n" + "\n".join(
            f"- {_word('PASS' if ch.ok else 'FAIL', _GREEN if ch.ok else _RED)} "
            f"`{ch.name}` {html.escape(ch.detail)}"
            for ch in snap.checks
        )
        if checks != self.checks_md.content:
            self.checks_md.content = checks
        cmd = snap.command
        self.vehicle_md.content = (
            f"**Vehicle** {self._link_text(v)} · "
            f"{v.flight_mode} · {'armed' if v.armed else 'disarmed'} · {'in air' if v.in_air else 'on ground'} · "
            f"battery {v.battery_percent:.0f} % · health {'ok' if v.health_ok else 'NOT OK'}\n\n"
            f"position NED {np.array2string(v.position_ned_m, precision=2)} m · yaw {np.degrees(v.yaw):.1f}° · "
            f"command F/R/D {cmd[0]:+.2f} {cmd[1]:+.2f} {cmd[2]:+.2f} m/s, {cmd[3]:+.1f}°/s · "
            f"velocity estimate's bias seen in the lines F/R/D {snap.velocity_bias[0]:+.2f} "
            f"{snap.velocity_bias[1]:+.2f} {snap.velocity_bias[2]:+.2f} m/s, attitude's tilt "
            f"roll/pitch "
            f"{snap.tilt_bias_deg[0]:+.1f}° {snap.tilt_bias_deg[1]:+.1f}°"
        )
        fresh = min(snap.messages_total - self._messages_seen, len(snap.messages))
        self._messages_seen = snap.messages_total
        if fresh > 0:
            self._log.extend(snap.messages[-fresh:])
        if fresh > 0 or not self.log_md.content:
            self._log = self._log[-12:]
            self.log_md.content = "**Messages**\n\n" + (
                "\n".join(f"- {m}" for m in reversed(self._log)) or "- none"
            )
        launch_ok = state == "ready" and not snap.onboard_link
        shown = f"{state} {bool(snap.onboard_link)}"
        selected = self.fleet.selected
        if self.fleet_md is not None:
            table = fleet_markdown(self.fleet)
            if table != self.fleet_md.content:
                self.fleet_md.content = table
        for c in list(self._clients.values()):
            if not c.ready:
                continue
            if c.vehicle != selected or not c.handles["launch"].label.endswith(selected):
                c.vehicle = selected
                c.handles["launch"].label = f"Launch {selected}".strip()
                c.handles["abort"].label = f"Abort {selected} (space)".replace("  ", " ")
                c.last_state = ""
            if c.last_state != shown:
                c.last_state = shown
                c.handles["launch"].disabled = not (launch_ok and c.operator)
            self._draw_picks(c)
            n = len(c.picked_px)
            if c.pick_note and n != c.pick_note_n:
                c.pick_note = ""  # the picks changed since the refusal
            text = f"picked: {n} line{'s' if n != 1 else ''}"
            if c.pick_note:
                text += f" — **{html.escape(c.pick_note)}**"
            if c.handles["picked_md"].content != text:
                c.handles["picked_md"].content = text

    def _draw_picks(self, c: _Client) -> None:
        """This browser's picks, as lines on its own view of the event image (the image itself
        is one for all browsers: one encoding per frame, however many watch)."""
        picks = list(c.picked_px)
        drawn = tuple(tuple(float(v) for v in p) for p in picks)
        if drawn == c.picks_drawn:
            return
        c.picks_drawn = drawn
        cam = self.runtime.camera
        segs = [
            seg
            for p in picks
            if (seg := clip_line(p, cam.cx, cam.cy, cam.width, cam.height)) is not None
        ]
        if c.picks_node is not None:
            c.picks_node.remove()
            c.picks_node = None
        if not segs:
            return
        # on the image, a millimetre towards the viewer so that the image does not hide them
        lift = -1e-3 * self.screen.R_world_screen[:, 2]
        pts = np.array([[self.screen.world_from_pixel(q) + lift for q in seg] for seg in segs])
        c.picks_node = c.client.scene.add_line_segments(
            "/event_view_picks", pts, PICKED, thickness=3.0, thickness_units="screen"
        )

    def _link_text(self, v) -> str:
        """Link and state age in words and colour: LINK (fresh), STALE (up but the state too old
        to launch), NO LINK."""
        age = v.telemetry_age_s
        shown = f"state {age * 1e3:.0f} ms old" if np.isfinite(age) else "no state yet"
        if not v.link_ok:
            return f"{_word('NO LINK', _RED)} ({shown})"
        if not stale_state(age, self.runtime.config.limits.telemetry_timeout_s):
            return f"{_word('LINK', _GREEN)} ({shown})"
        return f"{_word('STALE', _AMBER)} link, {shown}"

    def _update_plots(self, snap: Snapshot) -> None:
        hist = snap.gap_history
        if not hist:
            return
        step = max(1, len(hist) // 400)
        sel = hist[::step]
        t = np.array([s.t for s in sel])
        gaps = np.array([s.gaps for s in sel])
        refs = np.array([s.ref_gaps for s in sel])
        n = gaps.shape[1] // 2
        colors = [
            "#1f77b4",
            "#2ca02c",
            "#d62728",
            "#9467bd",
            "#8c564b",
            "#e377c2",
            "#17becf",
            "#bcbd22",
        ]
        for plot, off, scale in ((self.rho_plot, 1, 1.0), (self.theta_plot, 0, 180 / np.pi)):
            data = [t]
            series = [{"label": "t [s]"}]
            for i in range(n):
                j = 2 * i + off
                main = j == snap.main_gap
                col = colors[i % len(colors)]
                data += [gaps[:, j] * scale, refs[:, j] * scale]
                name = f"{'ρ' if off else 'θ'}{i}{' (main)' if main else ''}"
                series += [
                    {"label": name, "stroke": col, "width": 3 if main else 1.5},
                    {"label": "ref", "stroke": col, "dash": [8, 4], "width": 2},
                ]
            key = (id(plot), snap.main_gap, len(series))
            plot.data = tuple(data)
            if key not in self._plot_keys:
                self._plot_keys = {k for k in self._plot_keys if k[0] != id(plot)} | {key}
                plot.series = tuple(series)
        if snap.t_maneuver >= self.runtime.guidance.Tg_s and snap.maneuver_state in (
            "settling",
            "done",
        ):
            g = snap.gap_history
            at_tg = min(g, key=lambda s: abs(s.t - self.runtime.guidance.Tg_s))
            f = self.runtime.camera.fx
            rho_px = np.abs(at_tg.gaps[1::2]).mean() * f
            th_deg = np.degrees(np.abs(at_tg.gaps[0::2]).mean())
            self.gap_md.content = f"**Gap error at Tg**: ρ {rho_px:.2f} px · θ {th_deg:.2f}°"
        elif snap.maneuver_state == "running":
            self.gap_md.content = ""
