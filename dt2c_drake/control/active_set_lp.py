"""A linear program solved from the optimal vertex of its last solve (numpy).

The whole-body controller solves, in the steps that need them, small linear programs whose
data move little from one control step to the next (the reference factor's and the
collision dampers' fastest rates, :mod:`dt2c_drake.control.qp`). Their optimum then mostly
stays at the same vertex, or one or two pivots away. :class:`ActiveSetLp` keeps the active
set of the last optimum and, at the next solve, computes its vertex, certifies it by the
optimality conditions and, where they fail, pivots to a neighbouring vertex (a few at
most); where that does not reach a certified optimum it returns None, and the caller solves
the program otherwise (ProxQP) and hands the solution to :meth:`ActiveSetLp.adopt`.

The program, on z (n), in inequality form:

    min g^T z   s.t.   E z = f   (n_eq rows),   a_k^T z <= h_k   (constraint k)

with the constraints, in this order, z_j <= hi_j (n), -z_j <= -lo_j (n) and the rows
R z <= r (optional). An active set W: n - n_eq constraints held at equality; with
M = [E; a_W^T] its vertex solves M z = [f; h_W], and its multipliers M^T [y; lambda] = -g.
The vertex is optimal, to ``tolerance``, when it is feasible (every a_k^T z <= h_k) and
lambda >= 0 (a variable with lo = hi: its multiplier of either sign): the KKT conditions.
The pivots (the active-set form of the simplex method):

- feasible, some lambda_k < 0 (primal): leave constraint k along the direction p with
  M p = -e_k (the cost falls by lambda_k per unit), to the first constraint met;
- infeasible, lambda >= 0 (dual): the most violated constraint j enters, and the member k
  whose multiplier first reaches zero as j's grows (M^T u = a_j, min lambda_k / u_k over
  u_k > 0) leaves;
- neither (the composite simplex): the cost is shifted by sum_k (max(lambda_k, 0) -
  lambda_k) a_k, for which this vertex's multipliers are max(lambda, 0), dual pivots on it
  reach a feasible vertex, and primal pivots on the true cost go on from there.
"""

import math

import numpy as np
from scipy.linalg.lapack import dgetrf as _getrf
from scipy.linalg.lapack import dgetrs as _getrs

_INDEPENDENT = 1e-9  # a normal whose part outside the rows' span is below this: dependent
_MET = 1e-6  # adopt: a constraint this close to the point found otherwise is met there
COUNTS = ("kept", "pivoted", "missed")  # the names of ActiveSetLp.counts


class ActiveSetLp:
    """One linear program's active set, kept between solves (module docstring). ``n``
    variables, ``n_eq`` equality rows, ``n_rows`` inequality rows R z <= r (0: none);
    ``tolerance``: of the feasibility and optimality tests; ``max_pivots``: per solve."""

    def __init__(self, n: int, n_eq: int, n_rows: int, tolerance: float,
                 max_pivots: int) -> None:
        self.n, self.n_eq, self.n_rows = n, n_eq, n_rows
        self.tolerance = tolerance
        self.max_pivots = max_pivots
        self.kept = 0  # solves answered from the kept active set, no pivot
        self.pivoted = 0  # solves answered after pivots from it
        self.missed = 0  # solves not answered (no set kept, or the pivots did not reach one)
        self._normals = np.vstack((np.eye(n), -np.eye(n), np.zeros((n_rows, n))))
        self._bounds = np.zeros(2 * n + n_rows)
        self._rhs = np.zeros(n)
        self._M = np.zeros((n, n))
        self._minus_g = np.zeros(n)
        self._unit = np.zeros(n)  # a primal pivot's right-hand side -e_k
        self._active: np.ndarray | None = None  # the held constraints' indices

    def counts(self) -> dict[str, int]:
        """The solves answered at the kept vertex (``kept``), after pivots (``pivoted``) and
        not (``missed``: left to the caller)."""
        return dict(zip(COUNTS, (self.kept, self.pivoted, self.missed), strict=True))

    def reset(self) -> None:
        """Forgets the active set (the next :meth:`solve` misses)."""
        self._active = None

    def solve(self, g: np.ndarray, E: np.ndarray, f: np.ndarray, lo: np.ndarray,
              hi: np.ndarray, R: np.ndarray | None = None, r: np.ndarray | None = None
              ) -> np.ndarray | None:
        """The optimum z (n), from the kept active set's vertex and at most ``max_pivots``
        pivots, or None (no set kept, or no certified optimum reached; the set is then
        forgotten)."""
        if self._active is None:
            self.missed += 1
            return None
        self._set(lo, hi, R, r)
        z, pivots = self._iterate(g, E, f, lo == hi)
        if z is None:
            self.missed += 1
            self._active = None
        elif pivots:
            self.pivoted += 1
        else:
            self.kept += 1
        return z

    def adopt(self, z: np.ndarray, g: np.ndarray, E: np.ndarray, f: np.ndarray,
              lo: np.ndarray, hi: np.ndarray, R: np.ndarray | None = None,
              r: np.ndarray | None = None, multipliers: np.ndarray | None = None,
              within: float = _MET) -> np.ndarray | None:
        """Takes the active set of ``z``, an (approximate) optimum found otherwise (ProxQP's,
        regularised: a point inside its optimal face where that face is more than a vertex),
        with its ``multipliers`` if known (n of the bounds, then one per row; either sign):
        the constraints it meets within ``within`` (a fixed variable, lo = hi, first; of a
        degenerate vertex, which meets more than it needs, those of the largest multipliers,
        else the closest), each independent of those before, completed to n - n_eq with
        the constraints nearest to z (independent too), then pivoted as :meth:`solve` does.
        Returns the optimum reached (and keeps its set), else None (and keeps none)."""
        n, need = self.n, self.n - self.n_eq
        self._set(lo, hi, R, r)
        normals = self._normals
        gap = self._bounds - normals @ z
        fixed = lo == hi
        gap[:n][fixed] = -1.0  # a fixed variable first, at its upper bound
        gap[n:2 * n][fixed] = np.inf
        if R is not None:
            gap[2 * n + np.flatnonzero(~np.any(R != 0.0, axis=1))] = np.inf  # 0 z <= r
        order = np.argsort(gap, kind="stable")
        met = order[gap[order] <= within]
        if multipliers is not None:  # the strongest first, fixed ones first
            strength = np.abs(np.concatenate((multipliers[:n], multipliers[:n],
                                              multipliers[n:])))
            strength[gap < 0.0] = np.inf
            met = met[np.argsort(-strength[met], kind="stable")]
        candidates = [*met.tolist(), *order[gap[order] > within].tolist()]
        # Independent of those taken: orthonormal rows of E and of each normal taken.
        basis = np.zeros((n, n))
        basis[:self.n_eq] = np.linalg.qr(E.T)[0].T
        held = self.n_eq
        active = []
        for k in candidates:
            if len(active) == need or not math.isfinite(gap[k]):
                break
            normal = normals[k]
            residual = normal - (basis[:held] @ normal) @ basis[:held]
            norm = math.sqrt(float(residual @ residual))
            if norm > _INDEPENDENT * math.sqrt(float(normal @ normal)):
                basis[held] = residual / norm
                held += 1
                active.append(k)
        self._active = np.array(active, dtype=np.intp) if len(active) == need else None
        if self._active is None:
            return None
        vertex, _ = self._iterate(g, E, f, fixed)
        if vertex is None:
            self._active = None
        return vertex

    def _set(self, lo: np.ndarray, hi: np.ndarray, R: np.ndarray | None,
             r: np.ndarray | None) -> None:
        """The constraints' normals and bounds of this solve."""
        n = self.n
        self._bounds[:n] = hi
        np.negative(lo, out=self._bounds[n:2 * n])
        if R is not None:
            self._normals[2 * n:] = R
            self._bounds[2 * n:] = r

    def _iterate(self, g: np.ndarray, E: np.ndarray, f: np.ndarray, fixed: np.ndarray
                 ) -> tuple[np.ndarray | None, int]:
        """From the kept set's vertex: the certified optimum (or None) and the pivots made
        (module docstring); the kept set is updated with each pivot."""
        n_eq, tol = self.n_eq, self.tolerance
        normals, bounds, rhs = self._normals, self._bounds, self._rhs
        rhs[:n_eq] = f
        active, M, minus_g = self._active, self._M, self._minus_g
        np.negative(g, out=minus_g)
        M[:n_eq] = E
        # a fixed variable's bound (either side) holds a multiplier of either sign
        free_sign = (np.concatenate((fixed, fixed, np.zeros(self.n_rows, dtype=bool)))
                     if fixed.any() else None)
        cost, shifted = minus_g, False
        for pivots in range(self.max_pivots + 1):
            M[n_eq:] = normals[active]
            lu, pivot_order, info = _getrf(M)
            if info != 0:  # dependent constraints
                return None, pivots
            rhs[n_eq:] = bounds[active]
            # LU with partial pivoting is backward stable: z and the multipliers meet their
            # equations to rounding however the set is conditioned, so the tests below
            # certify them (a NaN fails them).
            z, _ = _getrs(lu, pivot_order, rhs)
            slack = bounds - normals @ z
            violated = int(slack.argmin())
            feasible = slack[violated] >= -tol
            if feasible and shifted:  # feasible again: back to the true cost
                cost, shifted = minus_g, False
            multipliers, _ = _getrs(lu, pivot_order, cost, trans=1)
            lam = multipliers[n_eq:]
            if free_sign is not None:
                lam[free_sign[active]] = 0.0
            leaving = int(lam.argmin())
            if feasible and lam[leaving] >= -tol:
                return z, pivots
            if pivots == self.max_pivots:
                return None, pivots
            if feasible:  # primal: leave constraint `leaving`
                unit = self._unit
                unit.fill(0.0)
                unit[n_eq + leaving] = -1.0
                p, _ = _getrs(lu, pivot_order, unit)
                rate = normals @ p
                rate[active] = 0.0
                blocking = (rate > tol).nonzero()[0]
                if not blocking.size:
                    return None, pivots  # unbounded: not one of ours
                steps = np.maximum(slack[blocking], 0.0) / rate[blocking]
                active[leaving] = blocking[steps.argmin()]
                continue
            if lam[leaving] < -tol:  # neither feasible: the cost shifted so that this
                # vertex is dual feasible (the composite simplex: dual pivots on the shifted
                # cost to a feasible vertex, then primal ones on the true cost)
                shift = np.maximum(lam, 0.0) - lam
                cost = cost + normals[active].T @ shift
                shifted = True
                lam = lam + shift
            # dual: the most violated constraint enters
            u, _ = _getrs(lu, pivot_order, normals[violated], trans=1)
            u_W = u[n_eq:]
            if free_sign is not None:
                u_W[free_sign[active]] = 0.0
            candidates = (u_W > tol).nonzero()[0]
            if not candidates.size:
                return None, pivots  # infeasible: not one of ours
            ratios = lam[candidates] / u_W[candidates]
            active[candidates[ratios.argmin()]] = violated
        return None, self.max_pivots
