"""The shared reading of the detector's measurement ports."""

import math

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from dt2c_drake.estimation.measurement import TargetMeasurementInputs


class _Consumer(LeafSystem):
    def __init__(self, with_time: bool = True) -> None:
        super().__init__()
        self.inputs = TargetMeasurementInputs(self, with_time)


def _context(valid: float, t_meas: float):
    system = _Consumer()
    context = system.CreateDefaultContext()
    system.inputs.X_CT.FixValue(context, RigidTransform([0.1, 0.2, 1.5]))
    system.inputs.valid.FixValue(context, [valid])
    system.inputs.measurement_time.FixValue(context, [t_meas])
    return system.inputs, context


def test_ports_are_the_detectors_outputs():
    names = [_Consumer().get_input_port(i).get_name() for i in range(3)]
    assert names == ["X_CT", "valid", "measurement_time"]
    assert _Consumer(with_time=False).num_input_ports() == 2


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


def test_X_CT_rows_are_the_pose_matrix():
    inputs, context = _context(1.0, 0.0)
    np.testing.assert_allclose(inputs.X_CT_rows(context),
                               RigidTransform([0.1, 0.2, 1.5]).GetAsMatrix4())
    assert inputs.is_valid(context)
