"""Drake's own failed checks, as pydrake raises them.

A failed ``DRAKE_DEMAND`` inside a pydrake call raises ``SystemExit`` whose message starts
with "Failure at" (measured with drake 1.51: e.g. the signed distance of two touching boxes,
``geometry/proximity/distance_to_shape_touching.cc``). ``SystemExit`` passes every
``except Exception``, so a caller that must not die on one catches it with
:func:`is_drake_failure` and re-raises everything else.
"""

DRAKE_FAILURE_PREFIX = "Failure at "


def is_drake_failure(exc: BaseException) -> bool:
    """Whether ``exc`` is a failed Drake check (module docstring), not a real exit."""
    return isinstance(exc, SystemExit) and str(exc).startswith(DRAKE_FAILURE_PREFIX)
