"""``evtau bench servo``: the cost of one velocity command, compiled kernels beside plain numpy.

One command is what the runtime computes for every line estimate: the tracked pixel lines
reprojected on the virtual plane (Eq. 6–7), the gaps and their tau references (Eq. 1–2), J and
the IBVS law (Eq. 3–5) with its safety checks, saturation. The case is the paper's descent
(Section V-B): the 4-line landing pad seen 1.5 m above the goal, 0.3 m off and 20° of yaw away,
the vehicle tilted 5°, half way through Tg. The baseline is the same math written with the
readable numpy functions (:mod:`evtau.geometry.lines`, :mod:`evtau.guidance.ibvs`) and
``np.linalg.svd`` / ``np.linalg.pinv``, as the runtime ran it before the kernels; both give the
same command (checked). Run side by side in one process; read the ratio, not the absolute times.

usage: evtau bench servo [--json] [--repeats N] [--config FILE] [--set KEY=VALUE]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from typing import Any

import numpy as np

from evtau._cli import add_common, emit, fail, load_from_args

__all__ = ["command_fn", "ground_segments", "kernel_command", "main", "numpy_command", "pad_case"]


def ground_segments(n: int, radius_m: float = 0.25, half_length_m: float = 0.3) -> np.ndarray:
    """``n`` segments (n, 2, 3) on the ground (NED z = 0) at n directions around the origin: a
    pattern of any size for timing the command against the number of lines."""
    a = np.pi * (np.arange(n) + 0.5) / n
    d = half_length_m * np.stack([np.cos(a), np.sin(a)], axis=1)
    # the line's distance from the origin varies as cos 3a: no point lies on every line
    centre = radius_m * np.cos(3.0 * a + 0.4)[:, None] * np.stack([-np.sin(a), np.cos(a)], axis=1)
    seg = np.zeros((n, 2, 3))
    seg[:, 0, :2] = centre - d
    seg[:, 1, :2] = centre + d
    return seg


def pad_case(config: Any, segments: np.ndarray | None = None) -> dict[str, Any]:
    """Start and goal lines of the landing pad (or of ``segments`` on the ground), planes and
    attitude of the benchmark command."""
    from evtau.geometry.frames import (
        matrix_from_euler,
        transform_from,
        virtual_from_camera_rotation,
    )
    from evtau.geometry.lines import hough_from_normalized, line_through_rotation
    from evtau.guidance.goal import lines_from_segments, planes_in_camera
    from evtau.sim.patterns import load_pattern

    R_bc = np.asarray(config.mounting.R_body_cam, dtype=float)
    if segments is None:
        segments = load_pattern("landing_pad").tracked_segments_m  # on the ground, NED z = 0
    ground = np.array([0.0, 0.0, 1.0, 0.0])

    def virtual_pose(pos: np.ndarray, yaw: float) -> np.ndarray:
        return transform_from(matrix_from_euler(0.0, 0.0, yaw) @ R_bc, pos)

    T_goal = virtual_pose(np.array([0.0, 0.0, -1.0]), 0.0)
    T_now = virtual_pose(np.array([0.3, -0.1, -2.5]), np.radians(20.0))
    roll, pitch = np.radians(5.0), np.radians(-3.0)
    R_vc = virtual_from_camera_rotation(roll, pitch, R_bc)
    lines_virtual = lines_from_segments(segments, T_now)
    # what the tracker reports: pixel lines of the tilted real camera
    fx, fy = config.camera.fx, config.camera.fy
    lines_px = hough_from_normalized(line_through_rotation(lines_virtual, R_vc.T), fx, fy)
    return {
        "goal": lines_from_segments(segments, T_goal),
        "lines0": lines_virtual,
        "lines_px": lines_px,
        "R_vc": R_vc,
        "R_bc": R_bc,
        "planes": planes_in_camera(np.broadcast_to(ground, (len(segments), 4)), T_now),
        "fx": fx,
        "fy": fy,
    }


def kernel_command(servo: Any, case: dict[str, Any], t: float) -> Any:
    """The runtime's command (a ServoCommand) for ``case``: the tracked pixel lines onto the
    virtual plane (Eq. 6–7), then the servo's compiled kernels."""
    from evtau.guidance.kernels import virtual_lines

    lines = virtual_lines(case["lines_px"], case["fx"], case["fy"], case["R_vc"])
    return servo.command(t, lines, case["planes"], weights=np.ones(len(lines)))


def command_fn(config: Any, segments: np.ndarray | None = None) -> Any:
    """A zero-argument callable computing the runtime's command for :func:`pad_case`'s case
    (the same kernels and servo the loop runs), for timing one command per tracker packet."""
    from evtau.guidance.servo import TauServo

    case = pad_case(config, segments)
    servo = TauServo(case["goal"], case["lines0"], config.guidance, config.limits, case["R_bc"])
    t = 0.5 * config.guidance.Tg_s
    return lambda: kernel_command(servo, case, t)


def numpy_command(servo: Any, case: dict[str, Any], t: float) -> tuple[np.ndarray, float]:
    """The command of :meth:`TauServo.command` with the numpy functions: (v_body (3,), yaw rate)."""
    from evtau.geometry.lines import (
        homogeneous_from_line,
        line_through_rotation,
        normalized_from_hough,
    )
    from evtau.guidance.gaps import features_near_goal
    from evtau.guidance.ibvs import interaction_matrix, reduced_interaction_matrix, saturate
    from evtau.guidance.servo import feedforward_lead

    lines = line_through_rotation(
        normalized_from_hough(case["lines_px"], case["fx"], case["fy"]), case["R_vc"]
    )
    s = features_near_goal(lines, servo.goal)
    gaps = (s - servo.goal).reshape(-1)
    ref, _ = servo.references.reference(t)
    rate = servo.references.reference(t + feedforward_lead(servo.guidance))[1]  # Eq. 3, led
    J4 = reduced_interaction_matrix(interaction_matrix(s, case["planes"]), case["R_bc"])
    sv = np.linalg.svd(homogeneous_from_line(s), compute_uv=False)
    sj = np.linalg.svd(J4, compute_uv=False)
    if sv[2] < 1e-3 * sv[0] or sj[0] / sj[-1] > servo.guidance.max_condition:
        raise RuntimeError("the benchmark case cannot servo")
    nu = np.linalg.pinv(J4) @ (rate - servo.gain(t) * (gaps - ref))
    lim = servo.limits
    sat = saturate(
        case["R_bc"] @ nu[:3], nu[3], lim.max_speed_m_s, np.radians(lim.max_yaw_rate_deg_s)
    )
    return sat.v_body, sat.yaw_rate


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="evtau bench servo", description=__doc__.split("\n")[0])
    add_common(parser)
    parser.add_argument("--repeats", type=int, default=3000, metavar="N", help="commands timed")
    args = parser.parse_args(argv)
    if args.repeats < 10:
        fail(f"--repeats must be ≥ 10, got {args.repeats}")
    config = load_from_args(args)
    from evtau.guidance.servo import TauServo

    case = pad_case(config)
    servo = TauServo(case["goal"], case["lines0"], config.guidance, config.limits, case["R_bc"])
    t = 0.5 * config.guidance.Tg_s

    def kernel(srv: Any = servo) -> tuple[np.ndarray, float]:
        cmd = kernel_command(srv, case, t)
        return cmd.v_body, cmd.yaw_rate

    # the same command, also unsaturated (the bound would hide a difference in magnitude)
    unbounded = replace(config.limits, max_speed_m_s=20.0, max_yaw_rate_deg_s=360.0)
    loose = TauServo(case["goal"], case["lines0"], config.guidance, unbounded, case["R_bc"])
    for srv in (servo, loose):
        v_np, w_np = numpy_command(srv, case, t)
        v_k, w_k = kernel(srv)  # also loads the compiled kernels before the timing
        if not (np.allclose(v_np, v_k, atol=1e-9) and abs(w_np - w_k) < 1e-9):
            fail(f"kernel and numpy commands differ: {v_k}, {w_k} vs {v_np}, {w_np}")

    def per_command_us(fn: Any) -> np.ndarray:
        out = np.empty(args.repeats)
        for i in range(args.repeats):
            t0 = time.perf_counter()
            fn()
            out[i] = time.perf_counter() - t0
        return out * 1e6

    # interleaved rounds, so a slow spell of the machine hits both alike
    k_us, n_us = [], []
    for _ in range(5):
        k_us.append(per_command_us(kernel))
        n_us.append(per_command_us(lambda: numpy_command(servo, case, t)))
    k, n = np.concatenate(k_us), np.concatenate(n_us)
    result = {
        "command_us_p50": float(np.percentile(k, 50)),
        "command_us_p99": float(np.percentile(k, 99)),
        "numpy_command_us_p50": float(np.percentile(n, 50)),
        "numpy_command_us_p99": float(np.percentile(n, 99)),
        "ratio_p50": float(np.percentile(n, 50) / np.percentile(k, 50)),
        "commands_per_s": float(1e6 / np.mean(k)),
        "numpy_commands_per_s": float(1e6 / np.mean(n)),
        "lines": len(case["goal"]),
    }
    text = (
        f"one command, {result['lines']} lines ({5 * args.repeats} each, interleaved):\n"
        f"  kernels: p50 {result['command_us_p50']:.1f} µs, p99 {result['command_us_p99']:.1f} µs"
        f" ({result['commands_per_s']:.0f} commands/s)\n"
        f"  numpy:   p50 {result['numpy_command_us_p50']:.1f} µs, "
        f"p99 {result['numpy_command_us_p99']:.1f} µs ({result['numpy_commands_per_s']:.0f}/s)\n"
        f"  ratio (p50): {result['ratio_p50']:.1f}×"
    )
    emit(result, args.json, text)
    return 0
