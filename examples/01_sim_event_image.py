"""01 — Simulated event image with the analytic lines overlaid.

Flies the simulated quadrotor over a pattern (default: the landing pad) while it translates, yaws
and descends, accumulates the last events into an image (ON red, OFF blue) and draws the analytic
ground-truth line of every tracked segment (green) on it.

usage: python examples/01_sim_event_image.py [--scene NAME] [--lighting good|dark]
                                             [--events N] [--out FILE.png] [--set KEY=VALUE]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from evtau.config import load_config
from evtau.sim import Simulation

SCALE = 2  # upscale for a readable picture


def event_image(events: np.ndarray, width: int, height: int) -> np.ndarray:
    """BGR image (H, W, 3): grey background, ON events red, OFF events blue."""
    img = np.full((height, width, 3), 40, np.uint8)
    on = events["p"] == 1
    img[events["y"][on], events["x"][on]] = (60, 60, 255)
    img[events["y"][~on], events["x"][~on]] = (255, 140, 40)
    return img


def draw_lines(img: np.ndarray, truth, cam, color=(80, 255, 80)) -> None:
    """Draw each tracked, visible line across the image (pixel centres at integer coordinates)."""
    shift = 4
    k = SCALE * (1 << shift)
    for (th, rho), vis, tracked in zip(truth.hough_px, truth.visible, truth.tracked, strict=True):
        if not (vis and tracked):
            continue
        c, s = np.cos(th), np.sin(th)
        p0 = np.array([cam.cx + rho * c, cam.cy + rho * s])
        d = np.array([-s, c]) * 1000.0
        a, b = p0 - d, p0 + d
        pa = tuple(int(round((x + 0.5) * k - 0.5 * (1 << shift))) for x in a)
        pb = tuple(int(round((x + 0.5) * k - 0.5 * (1 << shift))) for x in b)
        cv2.line(img, pa, pb, color, 1, cv2.LINE_AA, shift)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scene", default="landing_pad")
    parser.add_argument("--lighting", default="good", choices=("good", "dark"))
    parser.add_argument("--events", type=int, default=4000, help="events in the image")
    parser.add_argument(
        "--out", default=str(Path(__file__).parent / "output" / "01_sim_event_image.png")
    )
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    args = parser.parse_args()
    cfg = load_config(
        overrides=[f"sim.scene={args.scene}", f"sim.lighting={args.lighting}", *args.overrides]
    )
    sim = Simulation(cfg)
    cam = sim.camera
    sim.set_velocity_body(0.5, -0.3, 0.3, 20.0)  # forward, right, down m/s; yaw deg/s
    sim.advance(0.6)
    recent = []
    while sum(len(e) for e in recent) < args.events and sim.t_s < 5.0:
        recent.append(sim.advance(0.002).events)
    ev = np.concatenate(recent)[-args.events :]
    truth = sim.ground_truth(float(ev["t"][len(ev) // 2]) * 1e-6)
    img = event_image(ev, cam.width, cam.height)
    img = cv2.resize(img, None, fx=SCALE, fy=SCALE, interpolation=cv2.INTER_NEAREST)
    draw_lines(img, truth, cam)
    st = sim.state()
    label = (
        f"{args.scene}, {args.lighting}: {len(ev)} events, h = {st.height_m:.2f} m, "
        f"roll {np.degrees(st.euler_rad[0]):+.1f} pitch {np.degrees(st.euler_rad[1]):+.1f} deg"
    )
    cv2.putText(img, label, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (230, 230, 230), 1, cv2.LINE_AA)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), img)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
