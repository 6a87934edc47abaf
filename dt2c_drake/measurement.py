"""The detector's target measurement as the stages downstream of it read it.

Every detector of :mod:`dt2c_drake.vision` outputs ``X_CT`` (RigidTransform: {T} in {C}),
``valid`` (1; > 0.5 while X_CT is a current estimate) and ``measurement_time`` (1; the
capture time of that estimate). :class:`TargetMeasurementInputs` declares the matching input
ports on a consumer (the predictor, the PBVS, the whole-body controller) and applies one rule
for "a new measurement": a measurement is identified by its time; the same time (all NaN
times count as one) is the same measurement, read once.
"""

from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import Context, LeafSystem


class TargetMeasurementInputs:
    """The input ports ``X_CT``, ``valid`` and (``with_time``) ``measurement_time`` of
    ``system``, declared in this order; their handles are ``X_CT``, ``valid`` and
    ``measurement_time``."""

    def __init__(self, system: LeafSystem, with_time: bool = True) -> None:
        self.X_CT = system.DeclareAbstractInputPort("X_CT", AbstractValue.Make(RigidTransform()))
        self.valid = system.DeclareVectorInputPort("valid", 1)
        self.measurement_time = (system.DeclareVectorInputPort("measurement_time", 1)
                                 if with_time else None)

    def is_valid(self, context: Context) -> bool:
        return self.valid.Eval(context)[0] > 0.5

    def new_time(self, context: Context, last_seen: float) -> float | None:
        """The measurement_time of the valid measurement on the inputs if it is not the one
        stamped ``last_seen``; None if there is no new one. The time itself may be NaN (a
        broken detector): the consumer rejects it, and with ``last_seen`` NaN it is not new."""
        t_meas = self.measurement_time.Eval(context)[0]  # first: usually the one seen
        if t_meas == last_seen or (t_meas != t_meas and last_seen != last_seen):
            return None
        return t_meas if self.is_valid(context) else None

    def X_CT_rows(self, context: Context) -> list[list[float]]:
        """X_CT's 4 x 4 matrix as rows of floats."""
        return self.X_CT.Eval(context).GetAsMatrix4().tolist()
