"""The committed diagram SVGs (``dt2c diagrams``) match the diagrams the code builds."""

import re

import pytest

from dt2c_drake.analysis.diagrams import (
    FINGERPRINT_PREFIX,
    SVG_DIR,
    diagram_fingerprint,
    diagram_variants,
)
from dt2c_drake.experiment import build_experiment

VARIANTS = diagram_variants()


@pytest.mark.parametrize("stem", sorted(VARIANTS))
def test_committed_svg_is_up_to_date(stem):
    path = SVG_DIR / f"{stem}.svg"
    assert path.exists(), f"{path} is missing: run `dt2c diagrams`"
    match = re.search(re.escape(FINGERPRINT_PREFIX) + r" (\w+)", path.read_text())
    assert match, f"{path} has no fingerprint: run `dt2c diagrams`"
    diagram = build_experiment(VARIANTS[stem]).diagram
    assert match.group(1) == diagram_fingerprint(diagram), (
        f"{path} is stale: the diagram changed; run `dt2c diagrams`")


def test_every_stage_is_a_named_system_in_the_diagram():
    diagram = build_experiment(VARIANTS["dynamic_target_apvs"]).diagram
    names = {s.get_name() for s in diagram.GetSystems()}
    for stage in ("plant", "marker_detector", "target_predictor", "adaptive_pbvs",
                  "whole_body_controller", "velocity_interface", "target_driver",
                  "eye_in_hand_camera", "run_log", "run_log_signals"):
        assert stage in names
    assert "target_predictor" not in {
        s.get_name() for s in build_experiment(VARIANTS["dynamic_target_avs"]).diagram.GetSystems()}
