"""The float-specialised math of the 500 Hz control loop (marked: only here).

Between plant steps that evict the caches every numpy or pydrake call costs a few
microseconds, so the control-rate stages (the PBVS, the Kalman prediction, the whole-body QP's
inputs) do their small fixed-size algebra on Python floats, through these functions only.
Each is checked against Drake, scipy or numpy in ``tests/test_floatmath.py``. Outside the control
loop use ``RotationMatrix``, ``RollPitchYaw``, ``Quaternion``, ``AngleAxis`` or scipy's
``Rotation`` instead.
"""

import math
from collections.abc import Sequence

import numpy as np

Vec3 = tuple[float, float, float]


def quaternion(R: Sequence[Sequence[float]]) -> tuple[float, float, float, float]:
    """The unit quaternion (w, x, y, z) of the rotation matrix ``R`` (3 rows; nested lists
    from ``tolist()`` are the fast input), computed from its largest component first
    (Shepperd's method, as Eigen's), so that nothing cancels near 0 or pi. Its sign is the
    one that method gives (q and -q are the same rotation)."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = R
    trace = m00 + m11 + m22
    if trace > 0.0:
        s = math.sqrt(trace + 1.0)
        w = 0.5 * s
        s = 0.5 / s
        x, y, z = (m21 - m12) * s, (m02 - m20) * s, (m10 - m01) * s
    elif m00 >= m11 and m00 >= m22:
        s = math.sqrt(m00 - m11 - m22 + 1.0)
        x = 0.5 * s
        s = 0.5 / s
        w, y, z = (m21 - m12) * s, (m10 + m01) * s, (m20 + m02) * s
    elif m11 >= m22:
        s = math.sqrt(m11 - m22 - m00 + 1.0)
        y = 0.5 * s
        s = 0.5 / s
        w, z, x = (m02 - m20) * s, (m21 + m12) * s, (m01 + m10) * s
    else:
        s = math.sqrt(m22 - m00 - m11 + 1.0)
        z = 0.5 * s
        s = 0.5 / s
        w, x, y = (m10 - m01) * s, (m02 + m20) * s, (m12 + m21) * s
    return w, x, y, z


def axis_angle(R: Sequence[Sequence[float]]) -> tuple[float, Vec3]:
    """(theta, u) with R = exp(theta [u]x), theta in [0, pi], u a unit vector (floats).

    ``R``: a rotation matrix as 3 rows (nested lists from ``tolist()`` are the fast input).
    From its :func:`quaternion` (w, v): theta = 2 atan2(||v||, |w|), u = sign(w) v / ||v||;
    at theta = 0, u = (1, 0, 0). The same convention as Eigen's (and pydrake's)
    ``AngleAxis``.
    """
    w, x, y, z = quaternion(R)
    n = math.hypot(x, y, z)  # not sqrt(x^2 + ...): that underflows for tiny angles
    if n == 0.0:
        return 0.0, (1.0, 0.0, 0.0)
    theta = 2.0 * math.atan2(n, abs(w))
    if w < 0.0:
        n = -n
    return theta, (x / n, y / n, z / n)


Rows3 = tuple[Vec3, Vec3, Vec3]


def all_finite(x: np.ndarray | Sequence[float]) -> bool:
    """No NaN or inf in ``x``, an array or a list of floats (a finite sum settles it; else
    the exact test, e.g. when the sum overflows). An array's sum is taken over its
    ``tolist()``: for the small arrays of the control loop half the cost of ``x.sum()``."""
    total = sum(x.ravel().tolist()) if isinstance(x, np.ndarray) else sum(x)
    return math.isfinite(total) or bool(np.isfinite(x).all())


def mat_vec(R: Sequence[Sequence[float]], v: Sequence[float]) -> Vec3:
    """R v for a 3x3 ``R`` given as rows and a 3-vector, in floats."""
    (a, b, c), (d, e, f), (g, h, i) = R
    x, y, z = v
    return (a * x + b * y + c * z, d * x + e * y + f * z, g * x + h * y + i * z)


def norm(v: Sequence[float]) -> float:
    """||v|| of a 3-vector, in floats."""
    x, y, z = v
    return math.sqrt(x * x + y * y + z * z)


def cross(a: Sequence[float], b: Sequence[float]) -> Vec3:
    """a x b for 3-vectors, in floats."""
    a0, a1, a2 = a
    b0, b1, b2 = b
    return (a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0)


def rigid_inverse(X: np.ndarray) -> np.ndarray:
    """The inverse of a 4x4 rigid transform."""
    X_inv = np.eye(4)
    R_T = X[:3, :3].T
    X_inv[:3, :3] = R_T
    X_inv[:3, 3] = -R_T @ X[:3, 3]
    return X_inv

