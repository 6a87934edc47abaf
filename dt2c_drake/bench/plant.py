"""``dt2c bench plant``: the station's measured response to velocity steps.

Prints, for each step command, the time to reach 90 % of the commanded rate and the
overshoot, in the base frame, and the target's largest tracking error on the dynamic path.
``--time-step`` simulates the plant at another step than the scenarios' (the way to check
that the figures do not depend on it).
"""

import argparse
import json

from dt2c_drake.sim.response import station_scenario, step_response, target_tracking_error

_STEPS = {
    "base v_x 1.0 m/s": (0, 1.0),
    "base v_y 0.5 m/s": (1, 0.5),
    "base yaw rate 0.5 rad/s": (2, 0.5),
    "elbow 0.5 rad/s": (5, 0.5),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dt2c bench plant", description=__doc__)
    parser.add_argument("--json", help="also write the figures to this JSON file")
    parser.add_argument("--time-step", type=float,
                        help="plant step (s) instead of the scenarios' (the control period)")
    args = parser.parse_args(argv)
    step = args.time_step
    print(f"plant step {station_scenario('static_target', step).plant_step_s * 1e3:g} ms")
    results: dict[str, object] = {}
    for name, (axis, value) in _STEPS.items():
        r = step_response(axis, value, time_step_s=step)
        results[name] = r
        print(f"{name:28s} t90 {r['t90_s']:.3f} s  overshoot {r['overshoot_pct']:5.1f} %  "
              f"error at 1.5 s {r['final_error_pct']:.2f} %")
    error = target_tracking_error(step)
    results["target_max_error_m"] = error
    print(f"target path tracking: max position error {1000 * error:.3f} mm")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)
    return 0
