"""ProxQP for the whole-body controller: one dense solver set up once and warm-started every
step (:class:`WarmStartedQp`), and the linear programs of the largest feasible reference
factor (:class:`LargestFeasibleScale`, ``reference_scaling: exact``) and of a collision
damper's fastest rate (:class:`FastestRate`), each first solved from its last optimum's
active set (:class:`~dt2c_drake.control.active_set_lp.ActiveSetLp`: its vertex, or a few
simplex pivots on), by ProxQP where that reaches no certified optimum.
"""

import atexit
import dataclasses
import importlib.machinery
import importlib.util
import logging
import math
import sys
import types
import weakref
from collections.abc import Hashable
from pathlib import Path

import numpy as np

from dt2c_drake.control.active_set_lp import COUNTS, ActiveSetLp
from dt2c_drake.models import N
from dt2c_drake.params import PaperParams

_log = logging.getLogger(__name__)


def _load_proxsuite() -> types.ModuleType:
    """ProxSuite's baseline (SSE2) build, not the AVX2 one its package picks on an AVX2 CPU.

    The AVX2 build's results depend on where the heap puts its work arrays (its 32-byte
    vectors meet glibc's 16-byte-aligned blocks aligned or not), so a run's last digits
    would differ from one process to the next; the baseline build's do not (measured:
    docs/comparison.md, "Reproducibility"). The package's own loader imports the AVX2 build
    as soon as ``proxsuite`` is imported, and the two cannot share a process, so the
    baseline build is loaded by file and registered as ``proxsuite``: an ``import proxsuite``
    after this one gets it. If ``proxsuite`` was imported first, that build is used (logged:
    runs then repeat only up to the heap's alignment)."""
    if "proxsuite" in sys.modules:
        module = sys.modules["proxsuite"]
        if getattr(module, "__name__", "") != "proxsuite_pywrap":
            _log.warning("proxsuite was imported before dt2c_drake: its %s build is used, "
                         "whose results depend on the heap's alignment", getattr(
                             getattr(module, "_submodule", module), "__name__", "?"))
        return module
    spec = importlib.util.find_spec("proxsuite")
    folder = Path(spec.origin).parent
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        path = folder / f"proxsuite_pywrap{suffix}"
        if path.exists():
            spec = importlib.util.spec_from_file_location("proxsuite_pywrap", path)
            module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(module)
            sys.modules["proxsuite"] = module
            return module
    raise ImportError(f"proxsuite's baseline build proxsuite_pywrap is not in {folder}")


proxsuite = _load_proxsuite()

N_SLACK = 6
N_X = N + N_SLACK
SOLVED = proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
_COLD_START = proxsuite.proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
_WARM_START = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT


@dataclasses.dataclass(slots=True)
class QpSolution:
    """One control step's result. ``x`` = [qdot (9), delta (6)] as the solver returned it
    (not clipped); ``ok`` False: the solver failed or an input was not finite (then x is 0)."""

    x: np.ndarray
    ok: bool
    status: int  # ProxQP's QPSolverOutput value, or STATUS_NONFINITE_INPUT
    iterations: int
    solve_us: float  # wall time of ProxQP update (or init) + solve
    reference_scale: float = 1.0  # the factor B_v_E was scaled by to be reachable (<= 1)
    kinematics_us: float = 0.0  # wall time of the kinematics (Jacobian, Hessian, poses)
    build_us: float = 0.0  # wall time of the errors, weights, FoV reference, W, c, dampers
    X_WC: np.ndarray | None = None  # the camera pose at this step (None: not computed)

    @property
    def qdot(self) -> np.ndarray:
        return self.x[:N]

    @property
    def delta(self) -> np.ndarray:
        return self.x[N:]


# Every live solver, so that the ProxQP objects can be released at interpreter exit: pydrake
# never frees a Python LeafSystem (nor what it holds), and nanobind then reports each ProxQP
# object still alive as a leak on stderr.
_LIVE_SOLVERS: "weakref.WeakSet[WarmStartedQp]" = weakref.WeakSet()


@atexit.register
def _release_solvers() -> None:
    for solver in list(_LIVE_SOLVERS):
        solver.qp = None


class WarmStartedQp:
    """One ProxQP dense solver of ``n`` variables (``n_eq`` equalities, ``n_in`` inequality
    rows C x <= u and a box): ``init`` at the first solve (and after a failed one), then
    ``update`` + a solve warm-started from its previous result. ``max_iter_in``: ProxQP's cap
    on the inner iterations of each outer one (None: its default)."""

    def __init__(self, n: int, n_eq: int, eps_abs: float, eps_infeasible: float,
                 max_iter: int, n_in: int = 0, max_iter_in: int | None = None) -> None:
        self.qp = proxsuite.proxqp.dense.QP(n, n_eq, n_in, True)
        _LIVE_SOLVERS.add(self)
        self.qp.settings.eps_abs = eps_abs
        self.qp.settings.eps_primal_inf = eps_infeasible
        self.qp.settings.eps_dual_inf = eps_infeasible
        self.qp.settings.max_iter = max_iter
        if max_iter_in is not None:  # None: ProxQP's default
            self.qp.settings.max_iter_in = max_iter_in
        self.needs_init = True
        self._l = np.full(n_in, -np.inf) if n_in else None

    def solve_or_restart(self, problem: tuple, box_changed: bool, rows_changed: bool = True,
                         cost_changed: bool = True
                         ) -> tuple[proxsuite.proxqp.QPSolverOutput, int]:
        """:meth:`solve`; if that does not converge (a problem far from the last one can
        exhaust the iteration cap), once more from a cold start. The iterations of both."""
        status, iterations = self.solve(problem, box_changed, rows_changed, cost_changed)
        if status != SOLVED:
            self.needs_init = True
            status, more = self.solve(problem, True)
            iterations += more
        if status != SOLVED:
            self.needs_init = True
        return status, iterations

    def solve(self, problem: tuple, box_changed: bool, rows_changed: bool = True,
              cost_changed: bool = True) -> tuple[proxsuite.proxqp.QPSolverOutput, int]:
        """Solves ``problem`` = (W, c, G, b, x_lower, x_upper) or, with inequality rows,
        (W, c, G, b, x_lower, x_upper, C, u), warm-started from this solver's previous result;
        the box, the rows and the cost W, c are handed to the solver only if ``box_changed``,
        ``rows_changed``, ``cost_changed`` (since the last solve)."""
        qp = self.qp
        W, c, G, b, x_lower, x_upper = problem[:6]
        C, u = problem[6:] if len(problem) > 6 else (None, None)
        if self.needs_init:
            qp.settings.initial_guess = _COLD_START
            qp.init(W, c, G, b, C, self._l, u, x_lower, x_upper)
            qp.solve()
            # Only now: ProxQP 0.8 crashes warm-starting a first solve (no previous result).
            qp.settings.initial_guess = _WARM_START
            self.needs_init = False
        else:
            data = {"C": C, "u": u} if C is not None and rows_changed else {}
            if box_changed:
                data.update(l_box=x_lower, u_box=x_upper)
            if cost_changed:
                data.update(H=W, g=c)
            qp.update(A=G, b=b, **data)
            qp.solve()
        info = qp.results.info
        return info.status, info.iter


def _lp_solver(params: PaperParams, n: int, n_in: int = 0) -> WarmStartedQp:
    """A warm-started ProxQP solver for an LP of ``n`` variables on (1b)'s equalities, with
    the YAML's LP settings and its duality-gap test (an LP's residuals alone do not bound its
    optimum)."""
    p = params.whole_body_qp
    solver = WarmStartedQp(n, N_SLACK, p.scale_lp_eps_abs, p.scale_lp_eps_infeasible,
                           p.scale_lp_max_iter, n_in)
    solver.qp.settings.check_duality_gap = True
    solver.qp.settings.eps_duality_gap_abs = p.scale_lp_eps_abs
    return solver


def _active_set_lp(params: PaperParams, n: int, n_in: int = 0) -> ActiveSetLp:
    """The active set of an LP of ``n`` variables on (1b)'s equalities (and ``n_in`` rows),
    with the YAML's tolerance and pivot cap."""
    p = params.whole_body_qp
    return ActiveSetLp(n, N_SLACK, n_in, p.scale_lp_vertex_tolerance,
                       p.scale_lp_vertex_max_pivots)


def _inset_box(x_lower: np.ndarray, x_upper: np.ndarray, margin: float, lower: np.ndarray,
               upper: np.ndarray, inset: np.ndarray) -> None:
    """The box [x_lower, x_upper] inset on each side by ``margin`` / 2 of its range, into
    ``lower`` and ``upper`` (``inset``: scratch of the box's size): the LPs' margin."""
    np.subtract(x_upper, x_lower, out=inset)
    inset *= 0.5 * margin
    np.add(x_lower, inset, out=lower)
    np.subtract(x_upper, inset, out=upper)


class LargestFeasibleScale:
    """The largest factor in (0, 1] of b for which (1b)-(1d) stay feasible, with a margin:
    the largest alpha in [0, 1] for which G x = alpha b has a solution x in the box
    [x_lower, x_upper] inset on each side by ``scale_margin`` / 2 of its range (and, if any,
    the inequality rows C x <= u: vDT²C's dampers). The linear program
    max alpha s.t. [G  -b] [x; alpha] = 0, the inset box, the rows and 0 <= alpha <= 1,
    solved from the vertex of its last optimum's active set (exact: certified by the KKT
    conditions, after at most a few pivots), else by ProxQP (warm-started, with a tiny
    regularisation of every variable and strict infeasibility tolerances, from the YAML),
    whose solution's active set is then kept; the same alpha as HiGHS's simplex to 1e-9
    (tests)."""

    def __init__(self, params: PaperParams, n_in: int = 0) -> None:
        """``n_in``: the number of inequality rows of the QP (0: none)."""
        p = params.whole_body_qp
        n = N_X + 1
        self._solver = _lp_solver(params, n, n_in)
        self._C = np.zeros((n_in, n)) if n_in else None
        self._H = np.eye(n) * p.scale_lp_regularization
        self._g = np.zeros(n)
        self._g[N_X] = -1.0  # maximise alpha
        self._e_alpha = -self._g
        self._tolerance = p.scale_lp_certificate
        self._A = np.zeros((N_SLACK, n))
        self._rhs = np.zeros(N_SLACK)
        self._margin = p.scale_margin
        self._lower, self._upper = np.zeros(n), np.ones(n)  # alpha in [0, 1]
        self._inset = np.zeros(N_X)
        self._vertex = _active_set_lp(params, n, n_in)
        self._n_in = n_in

    def solve(self, G: np.ndarray, b: np.ndarray, x_lower: np.ndarray, x_upper: np.ndarray,
              C: np.ndarray | None = None, u: np.ndarray | None = None) -> float | None:
        """The factor, or None if the solver failed. (The margin: at alpha itself the
        feasible set of (1b)-(1d) is a single face of the box, on which ProxQP's strict
        infeasibility test fires.)

        A warm start can stop at a point whose residuals pass ProxQP's tests while alpha is
        short of the optimum: the result is certified by weak duality (for any multipliers
        y of the equalities, max alpha <= sum_i max(d_i l_i, d_i u_i), d = e_alpha - A^T y,
        with ProxQP's y; with inequality rows, + z^T u for their multipliers z >= 0 and
        d = e_alpha - A^T y - C^T z; either sign convention of y and z, ProxQP's first), and
        solved again from a cold start if the bound is further than ``scale_lp_certificate``
        above the alpha found. ``C`` (rows x 15) and ``u``: the QP's inequality rows, if the
        solver was made with them."""
        self._A[:, :N_X] = G
        self._A[:, N_X] = -b
        _inset_box(x_lower, x_upper, self._margin, self._lower[:N_X], self._upper[:N_X],
                   self._inset)
        rows = () if self._C is None else (self._C, u)
        if self._C is not None:
            self._C[:, :N_X] = C
        lp = (self._g, self._A, self._rhs, self._lower, self._upper, *rows)
        z = self._vertex.solve(*lp)
        if z is None:
            x = self._solve_proxqp(u)
            if x is None:
                return None
            z_rows_box = self._solver.qp.results.z  # ProxQP's: the rows', then the box's
            z = self._vertex.adopt(x, *lp, multipliers=np.concatenate(
                (z_rows_box[self._n_in:], z_rows_box[:self._n_in])))
            if z is None:
                z = x
        return min(max(float(z[N_X]), 0.0), 1.0)

    def counts(self) -> dict[str, int]:
        """How its LPs were answered (:meth:`ActiveSetLp.counts`)."""
        return self._vertex.counts()

    def _solve_proxqp(self, u: np.ndarray | None) -> np.ndarray | None:
        """ProxQP's solution [x; alpha] of the LP set up by :meth:`solve` (certified, see
        there), or None if it failed."""
        problem: tuple = (self._H, self._g, self._A, self._rhs, self._lower, self._upper)
        if self._C is not None:
            problem = (*problem, self._C, u)
        for _ in range(2):
            status, _ = self._solver.solve_or_restart(problem, True, cost_changed=False)
            if status != SOLVED:
                return None
            results = self._solver.qp.results
            alpha = float(results.x[N_X])
            if not math.isfinite(alpha):
                return None
            y, z = results.y, results.z
            if any(self._dual_bound(y, z, u, sign) - alpha <= self._tolerance
                   for sign in (1.0, -1.0)):
                break
            self._solver.needs_init = True
        return results.x

    def _dual_bound(self, y: np.ndarray, z: np.ndarray, u: np.ndarray | None, sign: float
                    ) -> float:
        """An upper bound of the largest alpha from the multipliers ``y`` of the equalities
        and (with inequality rows, bounds ``u``) ``z`` of the rows, taken with ``sign`` (+1:
        ProxQP's convention, tight at its optimum) (z's negative part is dropped: the bound
        holds for any z >= 0)."""
        d = self._e_alpha - sign * (y @ self._A)
        bound = 0.0
        if self._C is not None:
            z_in = np.maximum(sign * z[:self._C.shape[0]], 0.0)
            d -= z_in @ self._C
            bound = float(z_in @ u)
        return bound + float(np.maximum(d * self._lower, d * self._upper).sum())


class FastestRate:
    """The least a . qdot (a, 9: a damper's row) for which (1b)-(1d) stay feasible, with the
    reference scaling's margin: the LP min a . qdot s.t. G x = b and x in the box
    [x_lower, x_upper] inset on each side by ``scale_margin`` / 2 of its range, solved as
    :class:`LargestFeasibleScale`'s: from the vertex of the last optimum's active set, else
    by ProxQP with its settings (warm-started, a tiny regularisation). The rate of that x
    is returned, a rate some x in the inset box realises (to the solver's tolerance) and so
    one the QP can meet with room to spare; None if the solver failed. Each row's ``key`` (a
    collision pair) has its own active set and solver, started from that row's last LP: the
    LPs of different rows have their optima at different vertices, and a proximal solver
    started at another's takes hundreds of iterations to move there (measured:
    docs/collision.md)."""

    def __init__(self, params: PaperParams) -> None:
        p = params.whole_body_qp
        self._params = params
        self._solvers: dict[Hashable, tuple[WarmStartedQp, ActiveSetLp]] = {}
        self._H = np.eye(N_X) * p.scale_lp_regularization
        self._g = np.zeros(N_X)
        self._margin = p.scale_margin
        self._lower, self._upper, self._inset = np.zeros(N_X), np.zeros(N_X), np.zeros(N_X)

    def counts(self) -> dict[str, int]:
        """How its LPs were answered, over every pair (:meth:`ActiveSetLp.counts`)."""
        total = dict.fromkeys(COUNTS, 0)
        for _, vertex in self._solvers.values():
            for name, count in vertex.counts().items():
                total[name] += count
        return total

    def solve(self, a: np.ndarray, G: np.ndarray, b: np.ndarray, x_lower: np.ndarray,
              x_upper: np.ndarray, key: Hashable = None) -> float | None:
        """The rate for the row ``a`` (9) of ``key`` on the QP's G, b and box (class
        docstring)."""
        solvers = self._solvers.get(key)
        if solvers is None:
            solvers = self._solvers[key] = (_lp_solver(self._params, N_X),
                                            _active_set_lp(self._params, N_X))
        solver, vertex = solvers
        self._g[:N] = a
        _inset_box(x_lower, x_upper, self._margin, self._lower, self._upper, self._inset)
        lp = (self._g, G, b, self._lower, self._upper)
        x = vertex.solve(*lp)
        if x is None:
            status, _ = solver.solve_or_restart((self._H, *lp), True)
            if status != SOLVED:
                return None
            results = solver.qp.results
            x = vertex.adopt(results.x, *lp, multipliers=results.z)
            if x is None:
                x = results.x
        rate = float(x[:N] @ a)
        return rate if math.isfinite(rate) else None
