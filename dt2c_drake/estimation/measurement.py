"""The detector's target measurement as the stages downstream of it read it.

Every detector of :mod:`dt2c_drake.perception` outputs ``X_CT`` (RigidTransform: {T} in {C}),
``valid`` (1; > 0.5 while X_CT is a current estimate) and ``measurement_time`` (1; the
capture time of that estimate). :class:`GoalMeasurement` turns X_CT into the goal's pose
error X_CC* = X_CT X_TC* once per measurement (:func:`measured_pose_error`), for every stage.
:class:`TargetMeasurementInputs` declares the matching input ports on a consumer (the
predictor, the PBVS, the whole-body controller) and applies one rule for "a new
measurement": a measurement is identified by its time; the same time (all NaN times count as
one) is the same measurement, read once.
"""


from collections.abc import Sequence

from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import Context, LeafSystem

from dt2c_drake.floatmath import Rows3, Vec3, mat_vec

# measured_pose_error's result: (C_t_C*, C*_R_C as rows).
Goal = tuple[Vec3, Rows3]
# The goal ports' model value (allocation only): {C*} at {C}.
_AT_GOAL: Goal = ((0.0, 0.0, 0.0), ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)))


class GoalMeasurement(LeafSystem):
    """X_CC* = X_CT X_TC* (Sec. V) once per measurement: input ``X_CT`` (the detector's),
    output ``goal`` = (C_t_C*, C*_R_C as rows) of :func:`measured_pose_error`. Computed when
    pulled and cached on ``X_CT``: the predictor, the PBVS and the controller read one
    evaluation per detector output. ``X_TCstar`` (4 x 4): the goal {C*} in {T}."""

    def __init__(self, X_TCstar: Sequence[Sequence[float]]) -> None:
        super().__init__()
        self._X_TCstar = [[float(x) for x in row] for row in X_TCstar]
        self.X_CT = self.DeclareAbstractInputPort("X_CT", AbstractValue.Make(RigidTransform()))
        self.goal = self.DeclareAbstractOutputPort(
            "goal", lambda: AbstractValue.Make(_AT_GOAL), self._calc,
            prerequisites_of_calc={self.input_port_ticket(self.X_CT.get_index())})

    def _calc(self, context: Context, output: AbstractValue) -> None:
        output.set_value(measured_pose_error(
            self.X_CT.Eval(context).GetAsMatrix4().tolist(), self._X_TCstar))


class TargetMeasurementInputs:
    """The input ports (``with_goal``) ``goal`` (a :data:`Goal`, from
    :class:`GoalMeasurement`), ``valid``, (``with_time``) ``measurement_time`` and
    (``with_X_CT``) ``X_CT`` of ``system``, declared in this order; their handles are the
    ports' names."""

    def __init__(self, system: LeafSystem, with_time: bool = True,
                 with_X_CT: bool = False, with_goal: bool = True) -> None:
        self.goal = (system.DeclareAbstractInputPort("goal", AbstractValue.Make(_AT_GOAL))
                     if with_goal else None)
        self.valid = system.DeclareVectorInputPort("valid", 1)
        self.measurement_time = (system.DeclareVectorInputPort("measurement_time", 1)
                                 if with_time else None)
        self.X_CT = (system.DeclareAbstractInputPort("X_CT", AbstractValue.Make(RigidTransform()))
                     if with_X_CT else None)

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

    def goal_of(self, context: Context) -> Goal:
        """(C_t_C*, C*_R_C as rows) of the measurement on the inputs."""
        return self.goal.Eval(context)


def measured_pose_error(
    X_CT: Sequence[Sequence[float]], X_TCstar: Sequence[Sequence[float]]
) -> tuple[Vec3, Rows3]:
    """(C_t_C*, C*_R_C) of X_CC* = X_CT X_TC* (Sec. V); C_t_C* is the Kalman measurement m.

    ``X_CT``, ``X_TCstar``: their 4x4 (or 3x4) matrices as rows of floats (``tolist()``;
    arrays work too); C*_R_C is returned as rows."""
    (a, b, c, x), (d, e, f, y), (g, h, i, z) = X_CT[:3]
    R_TCstar = [row[:3] for row in X_TCstar[:3]]
    t_x, t_y, t_z = (row[3] for row in X_TCstar[:3])
    # X_CC* = X_CT X_TC*: p = p_CT + R_CT p_TC*, R = R_CT R_TC*; C*_R_C = R^T has the rows
    # R_TC*^T (row k of R_CT), i.e. R_CC*'s columns.
    C_t_Cstar = (x + (a * t_x + b * t_y + c * t_z), y + (d * t_x + e * t_y + f * t_z),
                 z + (g * t_x + h * t_y + i * t_z))
    R_CCstar_rows = [mat_vec(zip(*R_TCstar, strict=True), row)  # row k of R_CT R_TC*
                     for row in ((a, b, c), (d, e, f), (g, h, i))]
    c0, c1, c2 = zip(*R_CCstar_rows, strict=True)
    return C_t_Cstar, (c0, c1, c2)
