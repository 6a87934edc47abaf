"""``dt2c bench controller``: time per whole-body controller step (DT²C, HMC, vDT²C), in Python.

One step is what :class:`~dt2c_drake.control.controller.WholeBodyController` runs every control
period: kinematics (Jacobian, manipulator Hessian, poses), the weights and the FoV reference,
W, c and the dampers, and the ProxQP update + warm-started solve (``WholeBodyQp.step``).
The states come from a kinematic closed loop: the robot (integrating its own commands at the
paper's QP rate) follows a target that stands still, then drives a circle while turning, seen
without occlusion with millimetre noise; the reference B_v_E is the AVS law of
:mod:`dt2c_drake.control.pbvs` (not timed). Prints median and 99th percentile per step, the split
(kinematics / build / QP), the QP's median iterations and the resident memory growth over
the timed run (``/proc/self/statm``). At the start the AVS reference (about 2.4 m/s at
4.5 m) is beyond what DT²C's bounds can realise: those steps scale it down
(``WholeBodyQp.reference_factor``; with ``exact`` scaling a linear program, timed with the
build), counted in the output; ``--reference-scaling`` picks the scaling.

``--collision``: each controller also with the collision dampers
(:mod:`dt2c_drake.control.collision`), its goal {C*} brought to ``_NEAR_STANDOFF_M`` from the
board, which stands still, so that the camera's links settle within the dampers' influence
distance: the steps with a damper active are counted. Then once more with the target
closing in: after ``_CLOSING_AFTER_S`` still, it drives straight at the robot at
``_CLOSING_SPEED`` (its velocity handed to the dampers), so that the dampers ask for motion
away and each such row's fastest rate is an LP (the guard's steps of a run,
docs/collision.md): those steps are counted and timed apart. ``--repeats K`` runs the
near-board case K times per controller, the controllers alternated, and prints the median
and range of its figures over the steps with a row active: a shared host's speed drifts
from one run to the next by more than the changes these figures are meant to show.
"""

import argparse
import json
import os
import time
from collections.abc import Callable

import numpy as np
from pydrake.math import RotationMatrix
from scipy.spatial.transform import Rotation

from dt2c_drake.control.pbvs import camera_to_flange_in_base, pbvs_law
from dt2c_drake.control.policies import CONTROLLERS
from dt2c_drake.control.wholebody import REFERENCE_SCALINGS, WholeBodyQp
from dt2c_drake.estimation.measurement import measured_pose_error
from dt2c_drake.floatmath import axis_angle, rigid_inverse
from dt2c_drake.models import ARM_HOME, N_BASE, N
from dt2c_drake.params import paper_params

# The scenarios' home arm configuration (diagrams/*.yaml): the camera looks along +x of {B}.
_HOME_ARM = np.array(ARM_HOME)
_TARGET_AHEAD_M = 4.5  # initial distance camera -> target
_HOLD_S = 2.0  # the target stands still first
_TARGET_SPEED = 0.6  # m/s, then drives a circle
_TARGET_TURN_RATE = 0.05  # rad/s
_NOISE_M, _NOISE_RAD = 2e-3, 5e-3  # on the measured X_CT
_WARMUP_STEPS = 200
_NEAR_STANDOFF_M = 0.25  # --collision: {C*} this far from the board (the paper's: 0.7 m)
_CLOSING_AFTER_S = 10.0  # --collision, closing in: the target stands still this long,
_CLOSING_SPEED = 0.5  # m/s, then drives at the robot (its base backs at up to 1 m/s)


def _resident_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _over(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``values`` at the steps of ``mask``; [nan] if there are none (the statistics: nan)."""
    return values[mask] if mask.any() else np.full(1, np.nan)


def _target_path(X_WT0: np.ndarray, t: float, hold_s: float = _HOLD_S) -> np.ndarray:
    """X_WT at time t: still for ``hold_s``, then driving a circle with its board facing back
    at the robot."""
    X = X_WT0.copy()
    if t <= hold_s:
        return X
    s = t - hold_s
    r = _TARGET_SPEED / _TARGET_TURN_RATE
    heading = _TARGET_TURN_RATE * s
    # Drive along the initial +x_W direction, turning left; the board turns with the vehicle.
    X[:3, 3] += [r * np.sin(heading), r * (1.0 - np.cos(heading)), 0.0]
    X[:3, :3] = RotationMatrix.MakeZRotation(heading).matrix() @ X_WT0[:3, :3]
    return X


def _closing_path(X_WT0: np.ndarray, t: float, direction: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """X_WT and v_WT (3) at time t: still for ``_CLOSING_AFTER_S``, then driving along
    ``direction`` (3, unit, horizontal) at ``_CLOSING_SPEED``."""
    X = X_WT0.copy()
    if t <= _CLOSING_AFTER_S:
        return X, np.zeros(3)
    X[:3, 3] += (t - _CLOSING_AFTER_S) * _CLOSING_SPEED * direction
    return X, _CLOSING_SPEED * direction


def run(controller: str, steps: int, seed: int = 0, reference_scaling: str = "exact",
        collision: bool = False, closing: bool = False,
        collect: Callable[[], None] | None = None, collect_steps: range = range(0)
        ) -> dict[str, float]:
    """Runs ``steps`` timed controller steps (after a short warm-up) on the closed loop;
    ``collision``: with the collision dampers and the near goal; ``closing`` (with
    ``collision``): the target then drives at the robot (module docstring). ``collect``:
    called right before and right after each step of ``collect_steps`` (indices of the timed
    steps; an instruction count's toggle, :mod:`dt2c_drake.bench.instructions`)."""
    P = paper_params()
    X_TCstar = P.frames.X_TCstar()
    if collision:
        X_TCstar[:3, 3] *= _NEAR_STANDOFF_M / X_TCstar[2, 3]
    qp = WholeBodyQp(controller, P, reference_scaling, X_TCstar=X_TCstar,
                     collision=P.collision if collision else None)
    hold_s = np.inf if collision else _HOLD_S  # near the board, the target stands still
    dt = 1.0 / P.experiments.qp_rate_hz
    X_TCstar_rows = X_TCstar.tolist()
    C_t_E = rigid_inverse(qp.kinematics.X_EC)[:3, 3]
    q_lower, q_upper = qp.kinematics.q_lower, qp.kinematics.q_upper
    x_lower, x_upper = qp.policy.x_lower[:N], qp.policy.x_upper[:N]
    rng = np.random.default_rng(seed)
    q = np.concatenate([np.zeros(N_BASE), _HOME_ARM])
    kin = qp.kinematics.compute(q)
    X_CT0 = np.eye(4)
    X_CT0[:3, :3] = X_TCstar[:3, :3].T  # board facing the camera
    X_CT0[:3, 3] = [0.2, 0.1, _TARGET_AHEAD_M]
    X_WT0 = kin.X_WC @ X_CT0
    X_WC = kin.X_WC
    toward_robot = X_WC[:3, 3] - X_WT0[:3, 3]
    toward_robot[2] = 0.0
    toward_robot /= np.linalg.norm(toward_robot)
    v_WT = None
    # Filled now, so that their pages are resident before the memory is first read.
    total, cpu, qp_us, kin_us, build_us, iterations = (np.full(steps, np.nan) for _ in range(6))
    failures = scaled = damped = 0
    guard = np.zeros(steps, dtype=bool)  # closing: the steps with a fastest-rate LP
    rows = np.zeros(steps, dtype=bool)  # the steps with a collision damper's row active
    rss_start = rss_half = 0.0
    for k in range(-_WARMUP_STEPS, steps):
        if k == 0:
            rss_start = _resident_mb()
            qp.collision_steps = 0  # counted over the timed steps
            qp.fastest_rate_lps = 0
        elif k == steps // 2:
            rss_half = _resident_mb()
        t = (k + _WARMUP_STEPS) * dt
        if closing:
            X_WT, v_WT = _closing_path(X_WT0, t, toward_robot)
        else:
            X_WT = _target_path(X_WT0, t, hold_s)
        X_CT = rigid_inverse(X_WC) @ X_WT
        X_CT[:3, :3] = Rotation.from_rotvec(rng.normal(0.0, _NOISE_RAD, 3)).as_matrix() @ X_CT[
            :3, :3]
        X_CT[:3, 3] += rng.normal(0.0, _NOISE_M, 3)
        C_t_Cstar, Cstar_R_C = measured_pose_error(X_CT.tolist(), X_TCstar_rows)
        command = pbvs_law(C_t_Cstar, *axis_angle(Cstar_R_C))
        B_v_E = camera_to_flange_in_base(
            command.C_v_C, command.C_omega_C, kin.X_BC[:3, :3], C_t_E)
        lps = qp.fastest_rate_lps
        counted = collect is not None and k in collect_steps
        c0, t0 = time.thread_time(), time.perf_counter()
        if counted:
            collect()
        solution = qp.step(q, B_v_E, X_CT, v_WT=v_WT)
        if counted:
            collect()
        t1, c1 = time.perf_counter(), time.thread_time()
        if k >= 0:
            guard[k] = qp.fastest_rate_lps > lps
            rows[k] = qp.collision_rows_active > 0
            total[k] = (t1 - t0) * 1e6
            cpu[k] = (c1 - c0) * 1e6
            qp_us[k], kin_us[k], build_us[k] = (
                solution.solve_us, solution.kinematics_us, solution.build_us)
            iterations[k] = solution.iterations
            failures += not solution.ok
            scaled += solution.reference_scale < 1.0
            damped += qp.detectability_rows_active > 0
        qdot = np.clip(solution.qdot, x_lower, x_upper)
        yaw = q[2]
        R_WB = RotationMatrix.MakeZRotation(yaw).matrix()
        q[:2] += dt * R_WB[:2, :2] @ qdot[:2]  # base-frame rates -> world-frame
        q[2:] += dt * qdot[2:]
        np.clip(q, q_lower, q_upper, out=q)
        kin = qp.kinematics.compute(q)
        X_WC = kin.X_WC
    rss_end = _resident_mb()  # before the statistics below allocate
    lps = qp.lp_counts()
    guard_us, rows_us, rows_cpu = (_over(x, mask) for x, mask in (
        (total, guard), (total, rows), (cpu, rows)))
    return {
        "median_us": float(np.median(total)),
        "p99_us": float(np.percentile(total, 99)),
        "p99_cpu_us": float(np.percentile(cpu, 99)),  # this thread's CPU time: no preemption
        "qp_median_us": float(np.median(qp_us)),
        "kinematics_median_us": float(np.median(kin_us)),
        "build_median_us": float(np.median(build_us)),
        "iterations_median": float(np.median(iterations)),
        "iterations_max": float(iterations.max()),
        "failures": float(failures),
        "scaled_reference_steps": float(scaled),
        "damper_steps": float(damped),  # vDT²C: steps with a detectability damper active
        "relaxed_steps": float(qp.relaxed_steps),
        "backoff_steps": float(qp.backoff_steps),
        "collision_steps": float(qp.collision_steps),  # steps with a collision damper active
        "collision_relaxed_steps": float(qp.collision_relaxed_steps),  # the closest alone
        "rows_active_median_us": float(np.median(rows_us)),  # over the steps with a row
        "rows_active_p99_us": float(np.percentile(rows_us, 99)),
        "rows_active_p99_cpu_us": float(np.percentile(rows_cpu, 99)),
        "guard_steps": float(guard.sum()),  # steps with a fastest-rate LP (closing in)
        "guard_median_us": float(np.median(guard_us)),
        "guard_p99_us": float(np.percentile(guard_us, 99)),
        "other_steps_p99_us": float(np.percentile(total[~guard], 99)),
        "fastest_rate_lps": float(qp.fastest_rate_lps),
        # how the LPs were answered: at the last optimum's vertex, after pivots, by ProxQP
        **{f"{lp}_lps_{how}": float(n) for lp, counts in lps.items()
           for how, n in counts.items()},
        # the steps of collect_steps with a collision damper's row active
        "collected_rows_active_steps": float(rows[[k for k in collect_steps
                                                   if 0 <= k < steps]].sum()),
        "rss_growth_mb": rss_end - rss_start,
        "rss_growth_second_half_mb": rss_end - rss_half,  # 0: no growth per step
        "final_distance_C_Cstar_m": float(np.linalg.norm(C_t_Cstar)),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dt2c bench controller", description=__doc__.split(
        "\n")[0])
    parser.add_argument("--steps", type=int, default=20000, help="timed steps per controller")
    parser.add_argument("--reference-scaling", choices=REFERENCE_SCALINGS, default="exact",
                        help="how an unreachable reference is scaled (WholeBodyQp)")
    parser.add_argument("--collision", action="store_true",
                        help="each controller also with the collision dampers, near the board")
    parser.add_argument("--repeats", type=int, default=1, metavar="K",
                        help="with --collision: the near-board case K times per controller, "
                             "the controllers alternated, and the median and range of its "
                             "figures over the steps with a damper's row active (a shared "
                             "host's state drifts between runs)")
    parser.add_argument("--json", metavar="FILE", help="also write the figures to FILE")
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error("--steps must be >= 1")
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")
    results = {}
    print(f"{args.steps} steps per controller, load average {os.getloadavg()[0]:.2f} "
          f"on {os.cpu_count()} cores (the machine is shared: figures include that load)")
    for controller in CONTROLLERS:
        r = results[controller] = run(controller, args.steps,
                                      reference_scaling=args.reference_scaling)
        print(f"{controller:5s} median_us {r['median_us']:7.1f}  p99_us {r['p99_us']:7.1f}  "
              f"qp_median_us {r['qp_median_us']:6.1f}  iterations_median "
              f"{r['iterations_median']:4.0f}  rss_growth_mb {r['rss_growth_mb']:6.2f} "
              f"(second half of the run: {r['rss_growth_second_half_mb']:.2f})")
        print(f"      where time goes (medians): kinematics {r['kinematics_median_us']:.1f} us, "
              f"build {r['build_median_us']:.1f} us, QP update+solve {r['qp_median_us']:.1f} us;"
              f" p99 of the thread's CPU time {r['p99_cpu_us']:.1f} us (the wall-clock p99 "
              f"includes preemption); max iterations {r['iterations_max']:.0f}, failures "
              f"{r['failures']:.0f}, steps with an unreachable (scaled) reference "
              f"{r['scaled_reference_steps']:.0f}, final ||C_t_C*|| "
              f"{r['final_distance_C_Cstar_m']:.3f} m; solves backed off "
              f"{r['backoff_steps']:.0f}")
        if controller == "vdt2c":
            dt2c = results["dt2c"]
            print(f"      steps with a detectability damper active {r['damper_steps']:.0f}, "
                  f"solved without the dampers {r['relaxed_steps']:.0f}; against DT²C: "
                  f"median x{r['median_us'] / dt2c['median_us']:.2f}, p99 "
                  f"x{r['p99_us'] / dt2c['p99_us']:.2f}")
        if args.collision:
            near = results[f"{controller}+collision"] = run(
                controller, args.steps, reference_scaling=args.reference_scaling,
                collision=True)
            print(f"      with the collision dampers, {_NEAR_STANDOFF_M} m from the board: "
                  f"median_us {near['median_us']:.1f}  p99_us {near['p99_us']:.1f}; over the "
                  f"steps with a damper's row active: median_us "
                  f"{near['rows_active_median_us']:.1f}  p99_us {near['rows_active_p99_us']:.1f}"
                  f" (the thread's CPU time: {near['rows_active_p99_cpu_us']:.1f})"
                  f"  (steps with a damper active {near['collision_steps']:.0f} of {args.steps}, "
                  "solved with "
                  f"the closest alone {near['collision_relaxed_steps']:.0f}, failures "
                  f"{near['failures']:.0f}, final ||C_t_C*|| "
                  f"{near['final_distance_C_Cstar_m']:.3f} m)")
            closing = results[f"{controller}+closing"] = run(
                controller, args.steps, reference_scaling=args.reference_scaling,
                collision=True, closing=True)
            print(f"      the target then closing in at {_CLOSING_SPEED} m/s: median_us "
                  f"{closing['median_us']:.1f}  p99_us {closing['p99_us']:.1f}; steps with a "
                  f"fastest-rate LP {closing['guard_steps']:.0f} ({closing['fastest_rate_lps']:.0f}"
                  f" LPs): median_us {closing['guard_median_us']:.1f}  p99_us "
                  f"{closing['guard_p99_us']:.1f}; the other steps' p99_us "
                  f"{closing['other_steps_p99_us']:.1f}; the LPs answered at the last "
                  f"optimum's vertex / after pivots / by ProxQP: "
                  f"{closing['rate_lps_kept']:.0f} / {closing['rate_lps_pivoted']:.0f} / "
                  f"{closing['rate_lps_missed']:.0f} (failures {closing['failures']:.0f}, max "
                  f"ProxQP iterations {closing['iterations_max']:.0f})")
        print(f"      reference-factor LPs answered at the last optimum's vertex / after pivots"
              f" / by ProxQP: {r['scale_lps_kept']:.0f} / {r['scale_lps_pivoted']:.0f} / "
              f"{r['scale_lps_missed']:.0f}")
    if args.collision and args.repeats > 1:
        _repeat_near_board(results, args.steps, args.repeats, args.reference_scaling)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)
    return 0


_REPEATED = ("rows_active_median_us", "rows_active_p99_us", "rows_active_p99_cpu_us")


def _repeat_near_board(results: dict, steps: int, repeats: int, reference_scaling: str
                       ) -> None:
    """The near-board collision case ``repeats`` times per controller (its first run is the
    one already in ``results``), the controllers alternated so that the host's drift falls
    on all alike; prints and stores (``results[...]["repeats"]``) each figure of
    :data:`_REPEATED` per run, with the median and range."""
    runs = {c: [results[f"{c}+collision"]] for c in CONTROLLERS}
    for _ in range(repeats - 1):
        for controller in CONTROLLERS:
            runs[controller].append(run(controller, steps, reference_scaling=reference_scaling,
                                        collision=True))
    print(f"the collision dampers, {_NEAR_STANDOFF_M} m from the board, {repeats} runs per "
          "controller (alternated), over the steps with a damper's row active: median "
          "(range) of the runs")
    for controller, rs in runs.items():
        figures = {key: [r[key] for r in rs] for key in _REPEATED}
        results[f"{controller}+collision"]["repeats"] = figures
        print(f"{controller:5s} " + "  ".join(
            f"{key.removeprefix('rows_active_')} {np.median(v):.1f} ({min(v):.1f}-{max(v):.1f})"
            for key, v in figures.items()))
