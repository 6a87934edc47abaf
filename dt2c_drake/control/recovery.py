"""Target-loss recovery (ours, beyond the paper; ``loss_policy: recover``): what the servo does
between losing the target and re-acquiring it or giving up.

The paper's servo stops the robot once the target is lost (``loss_policy: stop``). With
``recover`` the servo's :class:`~dt2c_drake.control.pbvs.AdaptivePbvs` goes through phases by
the age of its last valid measurement (:func:`loss_phase`):

1. tracking, while the age is within ``lost_timeout_s`` (the paper's law, as with ``stop``);
2. coasting, for ``recovery.coast_s`` more (APVS and IPVS: the servos with a predictor):
   the same law on the predictor's extrapolation (APVS: eq. 11), which is capped at the
   filter's ``reset_timeout_s``;
3. searching, for ``recovery.search_s`` more: the camera turns, without translating, toward
   the target's predicted position (:func:`predicted_position`: the last one seen in {W},
   carried on at its estimated velocity over the coasting horizon, then held), with the
   orientation gain k_o of eq. (14b) (:func:`search_twist`);
4. lost: zero, and the robot stops, as the paper's.

A new valid measurement returns to tracking at any phase; the detector re-acquires the target
by its own acquisition rules (its history has timed out by then: ``detector.history_timeout_s``).
"""

import enum
import math

from dt2c_drake.control import gains
from dt2c_drake.floatmath import Vec3
from dt2c_drake.params import KoParams, RecoveryParams


class LossPhase(enum.IntEnum):
    """The servo's phase, as its ``phase`` output reports it."""

    LOST = 0
    TRACKING = 1
    COASTING = 2
    SEARCHING = 3


def loss_phase(age_s: float, lost_timeout_s: float, recovery: RecoveryParams | None,
               can_coast: bool) -> LossPhase:
    """The phase at ``age_s`` since the last valid measurement (NaN: none ever: LOST).
    Without ``recovery`` (the paper's stop) a loss is final; ``can_coast``: a prediction to
    coast on (APVS, IPVS)."""
    if age_s <= lost_timeout_s:
        return LossPhase.TRACKING
    if recovery is None or math.isnan(age_s):
        return LossPhase.LOST
    coast_end = lost_timeout_s + (recovery.coast_s if can_coast else 0.0)
    if age_s <= coast_end:
        return LossPhase.COASTING
    if age_s <= coast_end + recovery.search_s:
        return LossPhase.SEARCHING
    return LossPhase.LOST


def predicted_position(p_WT: Vec3, v_WT: Vec3, age_s: float, horizon_s: float) -> Vec3:
    """The target's position ``age_s`` after it was last seen at ``p_WT`` moving at ``v_WT``:
    carried on for at most ``horizon_s``, then held."""
    T = min(age_s, horizon_s)
    return (p_WT[0] + v_WT[0] * T, p_WT[1] + v_WT[1] * T, p_WT[2] + v_WT[2] * T)


def search_twist(C_p_T: Vec3, k_o: KoParams) -> Vec3:
    """C_omega_C turning the optical axis z toward the point ``C_p_T`` (in {C}): about
    z x C_p_T, at k_o(theta) theta (eq. 14b's law on the angle theta between them); zero on
    the axis, or for the point at the camera itself."""
    x, y, z = C_p_T
    s = math.hypot(x, y)  # |z x C_p_T|: the axis is (-y, x, 0) / s
    if s < 1e-12:
        return (0.0, 0.0, 0.0)
    theta = math.atan2(s, z)
    w = gains.k_o(theta, k_o) * theta / s
    return (-y * w, x * w, 0.0)
