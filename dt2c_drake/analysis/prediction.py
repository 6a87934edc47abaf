"""How well a servo's predictor foresees the goal: the error of the C_t_C* it would hand the
PBVS tau seconds from now if no measurement arrived in between, against the truth then.

At every logged sample t (while the target is tracked: the latest measurement younger than
the PBVS's ``lost_timeout_s``) the predictor's model of that instant (the run log's
``predictor_model``) is evaluated at t + tau:

- APVS: the Kalman model's C_t_C*,KF (eq. 11), in the camera frame it is fed in;
- IPVS: the IMM's vehicle carried to t + tau, put in {W} through the odometry's and the
  true base's poses at t + tau (as the servo does), its goal {C*} seen from the camera at
  t + tau.

The truth is C_t_C* of the plant's poses at t + tau. Both are the same quantity, the one eq.
(14a) acts on: what a frame dropped, occluded or late for tau would leave the servo with.
"""

from collections.abc import Mapping, Sequence

import numpy as np

from dt2c_drake.estimation.imm import frame_on_vehicle
from dt2c_drake.estimation.kalman import predict
from dt2c_drake.estimation.world_predictor import vehicle_in_world
from dt2c_drake.models import Board, on_vehicle
from dt2c_drake.params import paper_params

HORIZONS_S = (0.1, 0.2, 0.3, 0.4, 0.5)  # the 0.1-0.5 s ahead


def _predicted_C_t_Cstar(servo: str, model: Sequence[float], t: float, log: Mapping,
                         k: int, X_VCstar: tuple) -> np.ndarray | None:
    """The servo's C_t_C* for time ``t`` (the log's sample k) from ``model``."""
    if servo == "apvs":
        prediction = predict(model, t)
        return None if prediction is None else np.array(prediction[0])
    vehicle = vehicle_in_world(model, t, log["x_OB"][k].tolist(), log["q"][k][:3].tolist())
    if vehicle is None:
        return None
    _, p_WCstar, _ = frame_on_vehicle(vehicle, *X_VCstar)
    return log["R_WC"][k].T @ (np.array(p_WCstar) - log["p_WC"][k])


def prediction_errors(log: Mapping[str, np.ndarray], servo: str, X_TCstar: np.ndarray,
                      horizons_s: Sequence[float] = HORIZONS_S,
                      lost_timeout_s: float | None = None, board: Board = None
                      ) -> dict[float, np.ndarray]:
    """Per horizon tau, the errors ||C_t_C*,predicted - C_t_C*,true|| (m) at t + tau, for
    every tracked sample t with t + tau in the log (module docstring); ``servo`` ``apvs``
    or ``ipvs`` (the log has its ``predictor_model``; IPVS's also ``x_OB``); ``board``: the
    vehicle's, for IPVS's goal on it (:data:`~dt2c_drake.models.Board`)."""
    if servo not in ("apvs", "ipvs"):
        raise ValueError(f"prediction_errors: a predictive servo (apvs, ipvs), got {servo!r}")
    if "predictor_model" not in log:
        raise ValueError("prediction_errors: the log has no predictor_model (not a predictive "
                         "servo's run?)")
    timeout = paper_params().pbvs.lost_timeout_s if lost_timeout_s is None else lost_timeout_s
    t = log["t"]
    dt = float(np.median(np.diff(t)))
    rows = on_vehicle(X_TCstar, board)
    # C_t_C* true, every sample: R_CW (p_WC* - p_WC)
    truth = np.einsum("kji,kj->ki", log["R_WC"], log["p_WCstar"] - log["p_WC"])
    tracked = log["detection_age_s"] <= timeout
    errors = {}
    for tau in horizons_s:
        shift = round(tau / dt)
        found = []
        for j in np.flatnonzero(tracked[:len(t) - shift]):
            k = j + shift
            predicted = _predicted_C_t_Cstar(servo, log["predictor_model"][j].tolist(), t[k],
                                             log, k, rows)
            if predicted is not None:
                found.append(float(np.linalg.norm(predicted - truth[k])))
        errors[float(tau)] = np.array(found)
    return errors


def error_figures(errors: Mapping[float, np.ndarray]) -> dict[str, dict[str, float]]:
    """Per horizon (its label, e.g. ``"0.1"``): ``rmse_m``, ``median_m``, ``p95_m`` and the
    number of samples ``n``."""
    figures = {}
    for tau, e in errors.items():
        figures[f"{tau:g}"] = ({"rmse_m": float(np.sqrt(np.mean(e**2))),
                                "median_m": float(np.median(e)),
                                "p95_m": float(np.percentile(e, 95)), "n": int(e.size)}
                               if e.size else {"rmse_m": np.nan, "median_m": np.nan,
                                               "p95_m": np.nan, "n": 0})
    return figures
