"""The shared reading of the detector's measurement ports."""

import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import LeafSystem

from dt2c_drake.estimation.measurement import GoalMeasurement, TargetMeasurementInputs
from dt2c_drake.params import paper_params


class _Consumer(LeafSystem):
    def __init__(self, with_time: bool = True, with_X_CT: bool = False) -> None:
        super().__init__()
        self.inputs = TargetMeasurementInputs(self, with_time, with_X_CT)


GOAL = ((0.1, 0.2, 1.5), ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)))


def _context(valid: float, t_meas: float):
    system = _Consumer()
    context = system.CreateDefaultContext()
    system.inputs.goal.FixValue(context, AbstractValue.Make(GOAL))
    system.inputs.valid.FixValue(context, [valid])
    system.inputs.measurement_time.FixValue(context, [t_meas])
    return system.inputs, context


def test_ports_are_the_goal_and_the_detectors_outputs():
    names = [_Consumer().get_input_port(i).get_name() for i in range(3)]
    assert names == ["goal", "valid", "measurement_time"]
    assert _Consumer(with_time=False).num_input_ports() == 2
    consumer = _Consumer(with_time=False, with_X_CT=True)
    assert [consumer.get_input_port(i).get_name() for i in range(3)] == ["goal", "valid", "X_CT"]


@pytest.mark.parametrize("valid, t_meas, last_seen, expected", [
    (1.0, 0.5, 0.4, 0.5),         # a new measurement
    (1.0, 0.5, 0.5, None),        # the same one again
    (0.0, 0.5, 0.4, None),        # not valid
    (1.0, 0.5, math.nan, 0.5),    # the first one
    (1.0, math.nan, 0.4, "nan"),  # a broken time is new once (the consumer rejects it) ...
    (1.0, math.nan, math.nan, None),  # ... and not again
])
def test_a_measurement_is_identified_by_its_time(valid, t_meas, last_seen, expected):
    inputs, context = _context(valid, t_meas)
    result = inputs.new_time(context, last_seen)
    if expected == "nan":
        assert result is not None and math.isnan(result)
    else:
        assert result == expected


def test_the_goal_is_read_as_given():
    inputs, context = _context(1.0, 0.0)
    assert inputs.goal_of(context) == GOAL
    assert inputs.is_valid(context)


def test_goal_measurement_is_X_CT_X_TCstar_once_per_measurement():
    """GoalMeasurement's (C_t_C*, C*_R_C) is Drake's X_CT X_TC*; the output is cached on X_CT
    (one evaluation however often it is read), and follows a new X_CT."""
    X_TCstar = RigidTransform(paper_params().frames.X_TCstar())
    system = GoalMeasurement(X_TCstar.GetAsMatrix4())
    context = system.CreateDefaultContext()
    for X_CT in (RigidTransform(RollPitchYaw(0.1, -0.2, 3.0), [0.3, -0.1, 2.5]),
                 RigidTransform(RollPitchYaw(-0.4, 0.3, 2.8), [-0.2, 0.2, 4.0])):
        system.X_CT.FixValue(context, X_CT)
        goal = system.goal.Eval(context)
        assert system.goal.Eval(context) is goal
        X_CCstar = X_CT @ X_TCstar
        np.testing.assert_allclose(goal[0], X_CCstar.translation(), atol=1e-14)
        np.testing.assert_allclose(goal[1], X_CCstar.rotation().matrix().T, atol=1e-14)
