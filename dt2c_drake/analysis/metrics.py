"""Tracking metrics of Sec. VI: pose errors of {C} against {C*}, settling times, RMSEs, success.

Everything here is plain numpy on a run's log: a mapping of arrays over K samples (the runner
also saves it as NPZ; an ``np.load`` result works as is). The keys used here are

- ``t`` (K,) [s];
- ``p_WC`` (K, 3), ``R_WC`` (K, 3, 3): the true camera pose {C} in the world (optical frame:
  x right, y down, z out of the lens); ``p_WCstar``, ``R_WCstar``: the true desired pose {C*};
- ``detection_age_s`` (K,): time since the last valid detection, inf before the first;
- optionally ``qp_failures`` (K,) (cumulative count) and ``target_in_image`` (K,) bool.

The paper evaluates the errors in the Vicon frame {V}, whose z axis is vertical; the world
frame's z axis is vertical too, so the distance and the heading/elevation/roll angles below are
the same in {V} and in {W} (they are invariant to a common rotation about the vertical).

Sign convention of every angle error: the angle of {C*} minus the angle of {C}.
"""

import dataclasses
import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from dt2c_drake.params import ExperimentParams, paper_params

# The four error metrics of Table IV, in its column order.
METRICS = ("position_m", "roll_deg", "pitch_deg", "yaw_deg")

Log = Mapping[str, Any]


def _array(log: Log, key: str, tail: tuple[int, ...]) -> np.ndarray:
    """log[key] as a float array of shape (K, *tail), or a ValueError naming what is wrong."""
    if key not in log:
        raise ValueError(f"run log has no '{key}' (keys: {sorted(log.keys())})")
    a = np.asarray(log[key], dtype=float)
    if a.ndim != 1 + len(tail) or a.shape[1:] != tail:
        raise ValueError(f"run log '{key}' has shape {a.shape}, expected (K, {tail})")
    return a


def _samples(log: Log, key: str, tail: tuple[int, ...], num_samples: int) -> np.ndarray:
    a = _array(log, key, tail)
    if a.shape[0] != num_samples:
        raise ValueError(f"run log '{key}' has {a.shape[0]} samples, 't' has {num_samples}")
    return a


def _time(log: Log) -> np.ndarray:
    t = _array(log, "t", ())
    if t.size == 0:
        raise ValueError("run log 't' is empty")
    return t


def wrap_deg(angle_deg: np.ndarray | float) -> np.ndarray:
    """Wraps angles [deg] into (-180, 180]."""
    a = np.asarray(angle_deg, dtype=float)
    return a - 360.0 * np.ceil((a - 180.0) / 360.0)


# The level camera looking along world x: columns -y_W, -z_W, x_W (camera_angles).
_R_LEVEL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def camera_angles(R_WC: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Heading, elevation and bank [deg] of optical frames R_WC, shape (..., 3, 3).

    With z the optical axis (z column) and x the image's right axis (x column):
    heading psi = atan2(z_y, z_x), the direction of z in the world xy plane; elevation
    = atan2(z_z, hypot(z_x, z_y)), the angle of z above that plane; bank = the signed angle about
    z from the level right axis h = (sin psi, -cos psi, 0) (horizontal, perpendicular to z) to x,
    atan2((h x x) . z, h . x). They are Z-Y-X Euler angles of the camera: R_WC =
    Rz(heading) Ry(-elevation) R_level Rz(bank), R_level the level camera looking along world x
    (columns -y_W, -z_W, x_W). A positive bank turns x downwards. Heading and bank are undefined
    for a vertical optical axis (scipy then sets the bank to 0).
    """
    R = np.asarray(R_WC, dtype=float)
    # R_WC R_level^T = Rz(heading) Ry(-elevation) Rx(bank): scipy's intrinsic Z-Y-X angles.
    with warnings.catch_warnings():  # a vertical optical axis: scipy's gimbal-lock warning
        warnings.simplefilter("ignore", UserWarning)
        ypr = Rotation.from_matrix((R @ _R_LEVEL.T).reshape(-1, 3, 3)).as_euler(
            "ZYX", degrees=True)
    heading, pitch, bank = (a.reshape(R.shape[:-2]) for a in ypr.T)
    return heading, -pitch, bank


def pose_errors(log: Log) -> dict[str, np.ndarray]:
    """The four error signals of Table IV over the run, each shape (K,).

    With the :func:`camera_angles` of {C} and {C*} (heading, elevation, bank of the optical axis):

    - ``position_m``: e_p* = ||p_WC* - p_WC|| (Sec. VI's Euclidean distance error);
    - ``yaw_deg``: heading(C*) - heading(C), the angle between the optical axes' directions in
      the world xy plane, wrapped to (-180, 180] (Sec. VI's yaw error e_psi*);
    - ``pitch_deg``: elevation(C*) - elevation(C) (in [-180, 180]);
    - ``roll_deg``: bank(C*) - bank(C), wrapped: the rotation about the optical axis that is
      left once {C} is turned onto C*'s optical axis by yawing about the vertical and pitching
      about the level right axis. A pure roll R_WC = R_WC* Rz(theta) gives -theta.

    The three are differences of Euler angles, so they do not couple: {C*} has exactly C's
    heading, elevation and bank plus (yaw, pitch, roll). (The minimal rotation taking C's optical
    axis onto C*'s would instead leave a roll of ~yaw * pitch / 2 between level cameras.)
    Undefined for a vertical optical axis.
    """
    k = _time(log).shape[0]
    p_WC = _samples(log, "p_WC", (3,), k)
    p_WCstar = _samples(log, "p_WCstar", (3,), k)
    heading, elevation, bank = camera_angles(_samples(log, "R_WC", (3, 3), k))
    heading_star, elevation_star, bank_star = camera_angles(_samples(log, "R_WCstar", (3, 3), k))
    return {
        "position_m": np.linalg.norm(p_WCstar - p_WC, axis=1),
        "roll_deg": wrap_deg(bank_star - bank),
        "pitch_deg": elevation_star - elevation,
        "yaw_deg": wrap_deg(heading_star - heading),
    }


def settling_time(t: np.ndarray, err: np.ndarray, tol: float) -> float:
    """The first sample time from which |err| <= tol holds up to the end of the run.

    t[0] if the error is within tolerance throughout; t[-1] if the last sample is outside it
    (a run that never settles counts its end). NaN counts as outside. Sample-based: no
    interpolation between samples.
    """
    t = np.asarray(t, dtype=float)
    err = np.asarray(err, dtype=float)
    if t.shape != err.shape or t.ndim != 1 or t.size == 0:
        raise ValueError(f"settling_time needs equal non-empty 1-D t and err, got {t.shape}, "
                         f"{err.shape}")
    outside = np.flatnonzero(~(np.abs(err) <= tol))
    if outside.size == 0:
        return float(t[0])
    return float(t[min(outside[-1] + 1, t.size - 1)])


def rmse(err: np.ndarray) -> float:
    """Root mean square over the samples (the runner logs at a fixed rate)."""
    err = np.asarray(err, dtype=float)
    if err.size == 0:
        raise ValueError("rmse of an empty signal")
    return float(np.sqrt(np.mean(np.square(err))))


def rmse_until(t: np.ndarray, err: np.ndarray, t_end: float) -> float | None:
    """RMSE over the samples with t <= t_end (from the start of the run up to t_end); None
    when that window holds one sample or none (a signal settled from its first sample has
    no approach to take an RMSE of)."""
    t = np.asarray(t, dtype=float)
    keep = t <= t_end
    if np.count_nonzero(keep) < 2:
        return None
    return rmse(np.asarray(err, dtype=float)[keep])


def longest_detection_gap(t: np.ndarray, detection_age_s: np.ndarray) -> float:
    """The longest interval [s] without a valid detection, from ``detection_age_s``.

    The largest sampled detection age after the first detection, and the wait from t[0] to the
    first detection (the whole run if there is none). Sampled: a gap may exceed the value by up
    to one logging period.
    """
    t = np.asarray(t, dtype=float)
    age = np.asarray(detection_age_s, dtype=float)
    detected = np.flatnonzero(np.isfinite(age))
    if detected.size == 0:
        return float(t[-1] - t[0])
    first = detected[0]
    first_detection_time = t[first] - age[first]
    return float(max(first_detection_time - t[0], np.max(age[first:])))


def _tolerance(metric: str, params: ExperimentParams) -> float:
    if metric == "position_m":
        return params.settling_tolerance_position_m
    return params.settling_tolerance_angle_deg


def _final_name(metric: str) -> str:
    quantity, unit = metric.rsplit("_", 1)
    return f"final_{quantity}_error_{unit}"


def success_failures(lost_max_s: float, final_position_m: float, final_yaw_deg: float,
                     params: ExperimentParams | None = None,
                     final_age_s: float | None = None) -> list[str]:
    """Why a run fails the success criterion (empty: it succeeds).

    Success (ours, the issue's; params ``success_*``): the target is never undetected for longer
    than ``success_lost_max_s``, and at the final sample e_p* < ``success_position_m`` and
    |yaw error| < ``success_yaw_deg``. Given ``final_age_s`` (the detection age at the final
    sample: ``loss_policy: recover``), "re-acquired and converged": a loss may last, but the
    target is detected within ``success_lost_max_s`` of the end, and the final errors as above.
    """
    p = params or paper_params().experiments
    reasons = []
    if final_age_s is not None:
        if not final_age_s <= p.success_lost_max_s:
            reasons.append(f"target not re-acquired: undetected for the last {final_age_s:.3f}"
                           f" s > {p.success_lost_max_s} s")
    elif not lost_max_s <= p.success_lost_max_s:
        reasons.append(f"target undetected for {lost_max_s:.3f} s > {p.success_lost_max_s} s")
    if not final_position_m < p.success_position_m:
        reasons.append(f"final e_p* {final_position_m:.4f} m >= {p.success_position_m} m")
    if not abs(final_yaw_deg) < p.success_yaw_deg:
        reasons.append(f"final |yaw error| {abs(final_yaw_deg):.3f} deg >= {p.success_yaw_deg} deg")
    return reasons


def run_summary(log: Log, params: ExperimentParams | None = None,
                errors: Mapping[str, np.ndarray] | None = None,
                reacquire: bool = False) -> dict[str, Any]:
    """JSON-ready figures of one run (pass ``errors`` if :func:`pose_errors` is already known;
    ``reacquire``: the success criterion "re-acquired and converged" of
    :func:`success_failures`, for ``loss_policy: recover``).

    Keys: ``success`` (bool), ``failure_reasons`` (list of str), ``reacquired_and_converged``
    (bool: the criterion with ``reacquire``, whatever ``reacquire`` is), ``sim_s`` (t[-1]),
    ``lost_max_s`` (:func:`longest_detection_gap`), ``final_<q>_error_<unit>`` (the final
    sample's signed error, e.g. ``final_position_error_m``, ``final_yaw_error_deg``),
    ``rmse_<metric>`` (whole run, e.g. ``rmse_position_m``), ``settling_time_s`` (per metric,
    :func:`settling_time` with the Sec. VI tolerances), and when logged ``qp_failures`` (final
    count) and ``target_in_image_fraction``.
    """
    p = params or paper_params().experiments
    t = _time(log)
    e = pose_errors(log) if errors is None else errors
    age = _samples(log, "detection_age_s", (), t.size)
    lost_max_s = longest_detection_gap(t, age)
    final = (float(e["position_m"][-1]), float(e["yaw_deg"][-1]))
    reacquired = not success_failures(lost_max_s, *final, p, float(age[-1]))
    reasons = success_failures(lost_max_s, *final, p, float(age[-1]) if reacquire else None)
    summary: dict[str, Any] = {
        "success": not reasons,
        "failure_reasons": reasons,
        "reacquired_and_converged": reacquired,
        "sim_s": float(t[-1]),
        "lost_max_s": lost_max_s,
    }
    summary.update({_final_name(m): float(e[m][-1]) for m in METRICS})
    summary.update({f"rmse_{m}": rmse(e[m]) for m in METRICS})
    summary["settling_time_s"] = {m: settling_time(t, e[m], _tolerance(m, p)) for m in METRICS}
    if "qp_failures" in log:
        summary["qp_failures"] = int(_samples(log, "qp_failures", (), t.size)[-1])
    if "target_in_image" in log:
        summary["target_in_image_fraction"] = float(
            np.mean(_samples(log, "target_in_image", (), t.size)))
    return summary


@dataclasses.dataclass(frozen=True)
class RunErrors:
    """What :func:`strategy_table` needs of a run: small enough to return from a worker."""

    t: np.ndarray
    errors: Mapping[str, np.ndarray]
    success: bool

    @classmethod
    def from_log(cls, log: Log, params: ExperimentParams | None = None) -> "RunErrors":
        errors = pose_errors(log)
        summary = run_summary(log, params, errors)
        return cls(t=_time(log), errors=errors, success=summary["success"])


def _as_run_errors(run: "RunErrors | Log", params: ExperimentParams) -> RunErrors:
    if isinstance(run, RunErrors):
        return run
    if "R_WC" in run:
        return RunErrors.from_log(run, params)
    missing = [k for k in ("t", "errors", "success") if k not in run]
    if missing:
        raise ValueError(f"a run must be a RunErrors, a run log or a mapping with 't', 'errors' "
                         f"and 'success'; missing {missing}")
    return RunErrors(t=np.asarray(run["t"], dtype=float), errors=run["errors"],
                     success=bool(run["success"]))


def _mean_sd(values: Sequence[float]) -> tuple[float | None, float | None]:
    """Mean and sample SD (ddof=1; 0 for one value; None for none)."""
    if not values:
        return None, None
    a = np.asarray(values, dtype=float)
    sd = float(np.std(a, ddof=1)) if a.size > 1 else 0.0
    return float(np.mean(a)), sd


def _metric_entry(runs: Sequence[RunErrors], metric: str, tol: float) -> dict[str, Any]:
    settle = [settling_time(r.t, r.errors[metric], tol) for r in runs]
    ok = [r for r in runs if r.success]
    settle_ok = max((s for s, r in zip(settle, runs, strict=True) if r.success), default=None)
    windows = [rmse_until(r.t, r.errors[metric], settle_ok) for r in ok]
    settled_rmse = [value for value in windows if value is not None]
    whole_ok = [rmse(r.errors[metric]) for r in ok]
    whole_all = [rmse(r.errors[metric]) for r in runs]
    mean, sd = _mean_sd(settled_rmse)
    whole_mean, whole_sd = _mean_sd(whole_ok)
    whole_all_mean, whole_all_sd = _mean_sd(whole_all)
    return {
        "settling_time_s": settle_ok,
        "settling_time_all_runs_s": max(settle, default=None),
        # every successful run within tolerance from its first sample: no RMSE to report
        "settled_at_start": bool(ok) and not settled_rmse,
        "mean": mean,
        "sd": sd,
        "whole_run_mean": whole_mean,
        "whole_run_sd": whole_sd,
        "whole_run_all_mean": whole_all_mean,
        "whole_run_all_sd": whole_all_sd,
    }


def strategy_table(runs: Mapping[str, Sequence["RunErrors | Log"]],
                   params: ExperimentParams | None = None) -> dict[str, dict[str, Any]]:
    """Sec. VI's aggregation (Table IV), JSON-ready, one entry per strategy name.

    Each run is a :class:`RunErrors` (preferred: small), a mapping with ``t``, ``errors`` (the
    :func:`pose_errors` dict) and ``success``, or a whole run log. Per strategy: ``runs``,
    ``successes`` and, per metric of :data:`METRICS`:

    - ``settling_time_s``: the largest settling time (Sec. VI tolerances) over the strategy's
      successful runs (None if none); ``settling_time_all_runs_s`` the same over all its runs;
    - ``mean``, ``sd``: over the successful runs, of each run's RMSE from t = 0 up to
      ``settling_time_s`` (None if no successful run). The paper says its RMSEs are "computed
      starting from a defined settling time"; its magnitudes (1.88 m from a 4.75 m start) only
      fit an RMSE that includes the approach, i.e. up to the settling time, which is used here.
      A window of a single sample has no RMSE: if the metric was within tolerance from the
      first sample in every successful run, ``mean`` and ``sd`` are None and
      ``settled_at_start`` is True;
    - ``whole_run_mean``, ``whole_run_sd``: the whole-run RMSE over the successful runs;
      ``whole_run_all_mean``, ``whole_run_all_sd``: the same over all runs.

    SDs are sample SDs (ddof=1; the paper does not say), 0 for a single run.
    """
    p = params or paper_params().experiments
    table: dict[str, dict[str, Any]] = {}
    for strategy, strategy_runs in runs.items():
        records = [_as_run_errors(r, p) for r in strategy_runs]
        entry: dict[str, Any] = {
            "runs": len(records),
            "successes": sum(r.success for r in records),
        }
        for metric in METRICS:
            entry[metric] = _metric_entry(records, metric, _tolerance(metric, p))
        table[strategy] = entry
    return table
