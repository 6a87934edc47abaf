"""The run's log: ground truth and the pipeline's signals sampled at ``LOG_RATE_HZ``."""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import Context, LeafSystem

from dt2c_drake.perception.camera_model import camera_info
from dt2c_drake.perception.projection import target_visibility
from dt2c_drake.sim.scenario import Scenario

# Rate at which the logger samples the run (the metrics' time base).
LOG_RATE_HZ = 50.0

# What RunLogger records every sample (RunLogger.arrays derives the rest).
_RAW_KEYS = ("t", "X_WC", "X_WT", "p_WB", "p_WV", "detection_valid", "measurement_time",
             "markers_used", "B_v_E", "velocity_command", "qp_failures", "qp_info")


class RunLogger(LeafSystem):
    """Samples ground truth and the pipeline's signals at ``rate_hz`` into numpy rows.

    Publishing only (no state): the rows live in this object, one simulation per diagram.
    The publish event only copies the signals; what derives from them (the desired pose
    {C*}, whether the target is in the image, the detection age) is computed for all
    samples at once by :meth:`arrays`, outside the simulation loop.
    """

    def __init__(self, scenario: Scenario, rate_hz: float = LOG_RATE_HZ) -> None:
        super().__init__()
        pose = AbstractValue.Make(RigidTransform())
        self.X_WC = self.DeclareAbstractInputPort("X_WC", pose)
        self.X_WT = self.DeclareAbstractInputPort("X_WT", pose)
        self.X_WB = self.DeclareAbstractInputPort("X_WB", pose)
        self.target_state = self.DeclareVectorInputPort("target_state", 6)
        self.valid = self.DeclareVectorInputPort("valid", 1)
        self.measurement_time = self.DeclareVectorInputPort("measurement_time", 1)
        self.num_markers = self.DeclareVectorInputPort("num_markers", 1)
        self.B_v_E = self.DeclareVectorInputPort("B_v_E", 6)
        self.velocity_command = self.DeclareVectorInputPort("velocity_command", 9)
        self.qp_failures = self.DeclareVectorInputPort("qp_failures", 1)
        self.qp_info = self.DeclareVectorInputPort("qp_info", 4)
        self._info = camera_info(scenario.camera)
        self._X_TCstar = scenario.X_TCstar()
        self._rows: dict[str, list] = {key: [] for key in _RAW_KEYS}
        self.DeclarePeriodicPublishEvent(1.0 / rate_hz, 0.0, self._publish)

    def _publish(self, context: Context) -> None:
        rows = self._rows
        rows["t"].append(context.get_time())
        # Copies throughout: Eval's values are the context's cache, translation() a view.
        rows["X_WC"].append(self.X_WC.Eval(context).GetAsMatrix4())  # a new matrix
        rows["X_WT"].append(self.X_WT.Eval(context).GetAsMatrix4())
        rows["p_WB"].append(self.X_WB.Eval(context).translation().copy())
        rows["p_WV"].append(self.target_state.Eval(context)[:2].copy())
        rows["detection_valid"].append(self.valid.Eval(context)[0] > 0.5)
        rows["measurement_time"].append(self.measurement_time.Eval(context)[0])
        rows["markers_used"].append(self.num_markers.Eval(context)[0])
        rows["B_v_E"].append(self.B_v_E.Eval(context).copy())
        rows["velocity_command"].append(self.velocity_command.Eval(context).copy())
        rows["qp_failures"].append(self.qp_failures.Eval(context)[0])
        rows["qp_info"].append(self.qp_info.Eval(context).copy())

    def arrays(self) -> dict[str, np.ndarray]:
        """The run so far as arrays (K samples along the first axis): ``t``; the camera
        pose ``p_WC``, ``R_WC``, the desired one ``p_WCstar``, ``R_WCstar``, the target's
        ``p_WT``, ``R_WT``, ``p_WB``, the vehicle's ``p_WV`` (z = 0); ``target_in_image`` and
        ``markers_visible`` (true poses, :func:`target_visibility`); ``detection_valid``,
        ``markers_used``, ``detection_age_s`` (time since the latest valid measurement
        was captured, inf before the first); ``B_v_E``, ``velocity_command``,
        ``qp_failures``, ``reference_scale`` (the factor the controller scaled B_v_E by, 1:
        none; ``WholeBodyQp.reference_factor``) and ``qp_status`` (its ``qp_info``)."""
        raw = {key: np.asarray(values) for key, values in self._rows.items()}
        K = len(raw["t"])
        X_WC = raw.pop("X_WC").reshape(K, 4, 4)
        X_WT = raw.pop("X_WT").reshape(K, 4, 4)
        X_WCstar = X_WT @ self._X_TCstar
        visibility = [target_visibility(RigidTransform(X).inverse() @ RigidTransform(Y),
                                        self._info) for X, Y in zip(X_WC, X_WT, strict=True)]
        seen = np.maximum.accumulate(raw["detection_valid"]) if K else np.zeros(0, bool)
        t_meas = raw.pop("measurement_time")
        return {
            "t": raw["t"], "p_WC": X_WC[:, :3, 3], "R_WC": X_WC[:, :3, :3],
            "p_WCstar": X_WCstar[:, :3, 3], "R_WCstar": X_WCstar[:, :3, :3],
            "p_WT": X_WT[:, :3, 3], "R_WT": X_WT[:, :3, :3], "p_WB": raw["p_WB"].reshape(K, 3),
            "p_WV": np.column_stack([raw["p_WV"].reshape(K, 2), np.zeros(K)]),
            "target_in_image": np.array([v[0] for v in visibility], dtype=bool),
            "markers_visible": np.array([v[1] for v in visibility], dtype=int),
            "detection_valid": raw["detection_valid"], "markers_used": raw["markers_used"],
            "detection_age_s": np.where(seen, raw["t"] - t_meas, np.inf),
            "B_v_E": raw["B_v_E"].reshape(K, 6),
            "velocity_command": raw["velocity_command"].reshape(K, 9),
            "qp_failures": raw["qp_failures"],
            "reference_scale": raw["qp_info"].reshape(K, 4)[:, 3],
            "qp_status": raw["qp_info"].reshape(K, 4)[:, 2],
        }
