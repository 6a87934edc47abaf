"""Target trajectories: a static pose, or a hold followed by a smooth path with a cubic
timing law (Sec. VI-B: the Husky stands still for ``hold_s``, then follows a path with a
cubic timing law over ``duration_s``; a 10 m path in 10 s peaks at 1.5 m/s).

The path is a C2 cubic spline through the start point and the waypoints, its initial
tangent along the vehicle's initial heading, re-parameterised by arc length; the heading
follows the path tangent (driving backwards, ``reverse``: against it). A trajectory may
continue with another leg from where it ends (``then``: e.g. drive away, stop, reverse).
Everything is plain numpy and can be sampled at any t.
"""

import dataclasses

import numpy as np
from scipy.interpolate import CubicSpline

# Samples of the spline per metre of chord for the arc-length and heading tables.
_SAMPLES_PER_M = 400

# The cubic law's peak speed over its mean speed: max of d(s/L)/dtau, at tau = 1/2.
CUBIC_PEAK_TO_MEAN = 1.5


@dataclasses.dataclass(frozen=True)
class PlanarState:
    """Pose [x, y, yaw] of the vehicle frame in {W}, its rates, and its accelerations."""

    pose: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray


def cubic_timing(tau: float) -> tuple[float, float, float]:
    """s/L, d(s/L)/dtau, d2(s/L)/dtau2 of the cubic law 3 tau^2 - 2 tau^3, tau in [0, 1]."""
    tau = min(max(tau, 0.0), 1.0)
    return 3 * tau**2 - 2 * tau**3, 6 * tau - 6 * tau**2, 6 - 12 * tau


class TargetTrajectory:
    """The vehicle's planar motion: ``pose0`` = [x, y, yaw] held until ``hold_s``, then along
    the path through ``waypoints`` ([[x, y], ...]) in ``duration_s``, forwards or, with
    ``reverse``, backwards (its heading against the path's). No waypoints: static.

    ``then``: legs that follow, each (waypoints, hold_s, duration_s, reverse) with its hold
    counted from the end of the leg before and its path from where that leg ends."""

    def __init__(self, pose0: np.ndarray, waypoints: np.ndarray | list, hold_s: float = 0.0,
                 duration_s: float = 1.0, reverse: bool = False,
                 then: list[tuple[list, float, float, bool]] | None = None) -> None:
        self.pose0 = np.asarray(pose0, dtype=float).reshape(3)
        points = np.asarray(waypoints, dtype=float).reshape(-1, 2)
        self.hold_s = float(hold_s)
        self.duration_s = float(duration_s)
        self.reverse = reverse
        if len(points) and self.duration_s <= 0:
            raise ValueError(f"duration_s must be positive, got {duration_s}")
        self.length = 0.0
        self._next = None
        if len(points):
            self._build_path(points)
        if then:
            (next_points, next_hold, next_duration, next_reverse), *rest = then
            self._next = TargetTrajectory(self.state(self._own_end_time()).pose, next_points,
                                          self._own_end_time() + next_hold, next_duration,
                                          next_reverse, rest)

    def _build_path(self, points: np.ndarray) -> None:
        nodes = np.vstack([self.pose0[:2], points])
        chords = np.linalg.norm(np.diff(nodes, axis=0), axis=1)
        if np.any(chords < 1e-6):
            raise ValueError("waypoints must be distinct from each other and from the start")
        u_nodes = np.concatenate([[0.0], np.cumsum(chords)])
        path_yaw0 = self.pose0[2] + (np.pi if self.reverse else 0.0)
        heading0 = np.array([np.cos(path_yaw0), np.sin(path_yaw0)])
        self._spline = CubicSpline(u_nodes, nodes, bc_type=((1, heading0), (2, np.zeros(2))))
        u = np.linspace(0.0, u_nodes[-1], max(int(u_nodes[-1] * _SAMPLES_PER_M), 100))
        d1, d2 = self._spline(u, 1), self._spline(u, 2)
        speed = np.linalg.norm(d1, axis=1)
        ds = 0.5 * (speed[1:] + speed[:-1]) * np.diff(u)
        self._s_table = np.concatenate([[0.0], np.cumsum(ds)])
        self._u_table = u
        self._heading_table = self.pose0[2] + np.concatenate(  # the vehicle's, not the path's
            [[0.0], np.cumsum(np.diff(np.unwrap(np.arctan2(d1[:, 1], d1[:, 0]))))])
        self._curvature_table = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / speed**3
        self._curvature_rate_table = np.gradient(self._curvature_table, self._s_table)
        self.length = float(self._s_table[-1])

    @property
    def is_static(self) -> bool:
        return self.total_length == 0.0

    @property
    def total_length(self) -> float:
        """The path length of every leg."""
        return self.length + (self._next.total_length if self._next else 0.0)

    @property
    def peak_speed(self) -> float:
        """Peak path speed of the cubic law, 1.5 L / duration, the largest over the legs."""
        own = CUBIC_PEAK_TO_MEAN * self.length / self.duration_s if self.length else 0.0
        return max(own, self._next.peak_speed if self._next else 0.0)

    def _own_end_time(self) -> float:
        return self.hold_s + (self.duration_s if self.length else 0.0)

    def end_time(self) -> float:
        """When the last leg ends."""
        return self._next.end_time() if self._next else self._own_end_time()

    def state(self, t: float) -> PlanarState:
        """Pose, velocity and acceleration of the vehicle frame at time ``t``."""
        if self._next is not None and t > self._own_end_time():
            return self._next.state(t)
        if self.length == 0.0 or t <= self.hold_s:
            return PlanarState(self.pose0.copy(), np.zeros(3), np.zeros(3))
        L, D = self.length, self.duration_s
        f, df, ddf = cubic_timing((t - self.hold_s) / D)
        s, s_dot, s_ddot = L * f, L * df / D, L * ddf / D**2
        u = np.interp(s, self._s_table, self._u_table)
        p = self._spline(u)
        heading = np.interp(s, self._s_table, self._heading_table)
        kappa = np.interp(s, self._s_table, self._curvature_table)
        dkappa_ds = np.interp(s, self._s_table, self._curvature_rate_table)
        path_heading = heading + (np.pi if self.reverse else 0.0)
        tangent = np.array([np.cos(path_heading), np.sin(path_heading)])
        normal = np.array([-tangent[1], tangent[0]])
        velocity = np.array([*(s_dot * tangent), kappa * s_dot])
        acceleration = np.array([*(s_ddot * tangent + kappa * s_dot**2 * normal),
                                 kappa * s_ddot + dkappa_ds * s_dot**2])
        return PlanarState(np.array([p[0], p[1], heading]), velocity, acceleration)


def random_path(rng: np.random.Generator, pose0: np.ndarray, length_m: float,
                num_waypoints: int = 3, max_turn_deg: float = 60.0) -> np.ndarray:
    """Waypoints of a random smooth path of arc length ``length_m`` (within 1 mm) from
    ``pose0`` = [x, y, yaw]: equal chords whose heading turns by a uniform random angle in
    [-max_turn_deg, max_turn_deg] at each waypoint."""
    pose0 = np.asarray(pose0, dtype=float)
    turns = np.radians(rng.uniform(-max_turn_deg, max_turn_deg, num_waypoints))
    headings = pose0[2] + np.cumsum(turns) - turns[0] / 2
    steps = np.column_stack([np.cos(headings), np.sin(headings)]) * length_m / num_waypoints
    offsets = np.cumsum(steps, axis=0)
    for _ in range(5):  # the spline is a little longer than its chords: rescale to length
        scale = length_m / TargetTrajectory(pose0, pose0[:2] + offsets).length
        offsets *= scale
        if abs(scale - 1.0) < 1e-4:
            break
    return pose0[:2] + offsets


SIDES = ("left", "right")  # the turning side of line_arc_line: left is counter-clockwise


def line_arc_line(pose0: np.ndarray, lead_m: float, turn_deg: float, radius_m: float,
                  side: str, exit_m: float, step_m: float = 0.25,
                  max_arc_step_deg: float = 10.0) -> np.ndarray:
    """Waypoints ([[x, y], ...], the start excluded) sampled along a line-arc-line path from
    ``pose0`` = [x, y, yaw]: ``lead_m`` straight along the heading, a circular arc of
    ``turn_deg`` and ``radius_m`` turning to ``side`` ("left": counter-clockwise seen from
    above), then ``exit_m`` straight along the new heading. Nominal length lead + r phi +
    exit. Samples at equal spacing per piece, at most ``step_m`` apart and, on the arc, at most
    ``max_arc_step_deg`` apart, so that :class:`TargetTrajectory`'s spline through them keeps
    to the path: its length and heading change are the path's, its curvature on the arc is
    1/r but within a few samples of the arc's ends, where the C2 spline smooths the jump from
    the straight pieces' zero (overshooting by up to about 20 %)."""
    if side not in SIDES:
        raise ValueError(f"side must be one of {', '.join(SIDES)}, got {side!r}")
    if not (radius_m > 0.0 and 0.0 < turn_deg <= 360.0 and lead_m > 0.0 and exit_m >= 0.0
            and step_m > 0.0 and max_arc_step_deg > 0.0):
        raise ValueError(f"line_arc_line needs a positive radius, lead and steps, a turn in "
                         f"(0, 360] and an exit >= 0; got radius {radius_m}, turn {turn_deg}, "
                         f"lead {lead_m}, exit {exit_m}")
    x0, y0, yaw0 = np.asarray(pose0, dtype=float).reshape(3)
    sign = 1.0 if side == "left" else -1.0

    def straight(start: np.ndarray, heading: float, length: float) -> np.ndarray:
        s = np.linspace(0.0, length, int(np.ceil(length / step_m)) + 1)[1:]
        return start + s[:, None] * np.array([np.cos(heading), np.sin(heading)])

    def normal(heading: np.ndarray | float) -> np.ndarray:  # unit, towards the arc's centre
        return sign * np.column_stack([-np.sin(heading), np.cos(heading)])

    lead = straight(np.array([x0, y0]), yaw0, lead_m)
    phi = np.radians(turn_deg)
    arc_step = min(np.radians(max_arc_step_deg), step_m / radius_m)
    angles = np.linspace(0.0, phi, int(np.ceil(phi / arc_step)) + 1)[1:]
    centre = lead[-1] + radius_m * normal(yaw0)[0]
    arc = centre - radius_m * normal(yaw0 + sign * angles)
    return np.vstack([lead, arc, straight(arc[-1], yaw0 + sign * phi, exit_m)])
