"""The active-set LP (dt2c_drake.control.active_set_lp): its vertices against HiGHS's simplex
(scipy), on random programs: adopted from an optimum, kept across small changes of the data,
pivoted to the new optimum where they are no longer optimal, never a vertex that is not."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from dt2c_drake.control.active_set_lp import ActiveSetLp
from dt2c_drake.params import paper_params

N_VARS, N_EQ, N_ROWS = 8, 3, 2
_QP = paper_params().whole_body_qp
TOLERANCE, MAX_PIVOTS = _QP.scale_lp_vertex_tolerance, _QP.scale_lp_vertex_max_pivots


def lp_solver(rows: bool, max_pivots: int = MAX_PIVOTS) -> ActiveSetLp:
    return ActiveSetLp(N_VARS, N_EQ, N_ROWS if rows else 0, TOLERANCE, max_pivots)


def random_lp(seed: int, rows: bool, zero_costs: int = 0) -> tuple:
    """(g, E, f, lo, hi, R, r) of a feasible, bounded LP: E z0 = f and R z0 <= r at a z0
    inside the box; the first ``zero_costs`` costs 0 (an optimal face, not a vertex)."""
    rng = np.random.default_rng(seed)
    lo = -rng.uniform(0.2, 2.0, N_VARS)
    hi = rng.uniform(0.2, 2.0, N_VARS)
    z0 = rng.uniform(0.5 * lo, 0.5 * hi)
    E = rng.normal(size=(N_EQ, N_VARS))
    R = rng.normal(size=(N_ROWS, N_VARS)) if rows else None
    r = R @ z0 + rng.uniform(0.0, 0.5, N_ROWS) if rows else None
    g = rng.normal(size=N_VARS)
    g[:zero_costs] = 0.0
    return g, E, E @ z0, lo, hi, R, r


def highs(g, E, f, lo, hi, R=None, r=None):
    result = linprog(g, A_eq=E, b_eq=f, A_ub=R, b_ub=r, bounds=list(zip(lo, hi, strict=True)),
                     method="highs")
    assert result.status == 0
    return result


def assert_optimal(z, lp, optimum):
    g, E, f, lo, hi, R, r = lp
    assert g @ z == pytest.approx(optimum, abs=1e-9)
    np.testing.assert_allclose(E @ z, f, atol=1e-9)
    assert np.all(z >= lo - 1e-9) and np.all(z <= hi + 1e-9)
    if R is not None:
        assert np.all(R @ z <= r + 1e-9)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31), rows=st.booleans(),
       step=st.floats(1e-6, 1e-2))
def test_a_kept_active_set_gives_the_optimum_or_none(seed, rows, step):
    """The vertex adopted from HiGHS's optimum is optimal; after a small change of every
    datum, the solve from the kept set (its vertex, or a few pivots on) is HiGHS's optimum
    of the new program, or None: never a vertex that is not optimal."""
    lp = random_lp(seed, rows)
    solver = lp_solver(rows)
    vertex = solver.adopt(highs(*lp).x, *lp)
    assert vertex is not None
    assert_optimal(vertex, lp, highs(*lp).fun)
    rng = np.random.default_rng(seed + 1)
    g, E, f, lo, hi, R, r = lp
    moved = (g + step * rng.normal(size=g.shape), E + step * rng.normal(size=E.shape),
             f + step * rng.normal(size=f.shape), lo - step * rng.uniform(size=lo.shape),
             hi + step * rng.uniform(size=hi.shape),
             None if R is None else R + step * rng.normal(size=R.shape),
             None if r is None else r + step * rng.uniform(size=r.shape))
    z = solver.solve(*moved)
    if z is not None:
        assert_optimal(z, moved, highs(*moved).fun)
    assert solver.kept + solver.pivoted + solver.missed == 1


def test_small_changes_keep_the_vertex():
    """A program moving little between solves is answered from its kept set."""
    g, E, f, lo, hi, R, r = random_lp(3, True)
    solver = lp_solver(True)
    assert solver.adopt(highs(g, E, f, lo, hi, R, r).x, g, E, f, lo, hi, R, r) is not None
    for k in range(1, 6):
        lp = (g, E, f * (1.0 + 1e-4 * k), lo, hi, R, r)
        z = solver.solve(*lp)
        assert z is not None
        assert_optimal(z, lp, highs(*lp).fun)
    assert (solver.kept, solver.missed) == (5, 0)


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4, 5, 7, 8])  # 6: both copies at bounds
def test_a_point_inside_the_optimal_face_is_crossed_over_to_an_optimal_vertex(seed):
    """Two copies of one variable (the same column, cost and bounds) make the optimum a face
    along their difference: the midpoint of its two ends (as a regularised solver returns a
    point inside a face) is completed to an optimal vertex."""
    g, E, f, lo, hi, R, r = random_lp(seed, seed % 2 == 0)
    E[:, 1], g[1], lo[1], hi[1] = E[:, 0], g[0], lo[0], hi[0]
    if R is not None:
        R[:, 1] = R[:, 0]
    lp = (g, E, f, lo, hi, R, r)
    optimum = highs(*lp).fun
    split = np.r_[1.0, -1.0, np.zeros(N_VARS - 2)]
    ends = [highs(g + sign * 1e-5 * split, E, f, lo, hi, R, r).x for sign in (1.0, -1.0)]
    inside = 0.5 * (ends[0] + ends[1])
    assert abs(ends[0][0] - ends[1][0]) > 1e-3  # the face is more than a vertex
    solver = lp_solver(R is not None)
    vertex = solver.adopt(inside, *lp)
    assert vertex is not None
    assert_optimal(vertex, lp, optimum)


@pytest.mark.parametrize("rows", [False, True])
def test_a_set_no_longer_optimal_is_pivoted_to_the_new_optimum(rows):
    """Where the cost turns (the multipliers change sign: primal pivots), the box shrinks
    past the vertex's basic variables (it is infeasible: dual pivots), or both (composite
    pivots), the solve pivots from the kept set to HiGHS's optimum of the new program
    (however many pivots that takes); past ``max_pivots`` it gives None and forgets the
    set."""
    lp = random_lp(5, rows)
    g, E, f, lo, hi, R, r = lp
    solver = lp_solver(rows, max_pivots=4 * N_VARS)
    vertex = solver.adopt(highs(*lp).x, *lp).copy()
    turned = (-g, E, f, lo, hi, R, r)
    assert_optimal(solver.solve(*turned), turned, highs(*turned).fun)
    solver.adopt(highs(*lp).x, *lp)
    inside = ~(np.isclose(vertex, hi) | np.isclose(vertex, lo))
    assert np.any(inside)
    below = hi.copy()
    below[inside] = np.maximum(vertex[inside] - 1e-2, 0.5 * (lo[inside] + vertex[inside]))
    shrunk = (g, E, f, lo, below, R, r)
    assert_optimal(solver.solve(*shrunk), shrunk, highs(*shrunk).fun)
    solver.adopt(highs(*lp).x, *lp)
    both = (-g, E, f, lo, below, R, r)  # neither feasible: the composite pivots
    assert_optimal(solver.solve(*both), both, highs(*both).fun)
    assert solver.pivoted == 3 and solver.kept == solver.missed == 0
    solver.adopt(highs(*lp).x, *lp)
    solver.max_pivots = 0
    assert solver.solve(*turned) is None and solver.missed == 1
    assert solver.solve(*lp) is None and solver.missed == 2  # forgotten


def test_a_fixed_variable_takes_either_multiplier():
    """A variable with lo = hi (a joint whose box collapsed) is held at its value whatever
    its multiplier's sign."""
    g, E, f, lo, hi, _, _ = random_lp(7, False)
    z = highs(g, E, f, lo, hi).x
    lo, hi = lo.copy(), hi.copy()
    lo[0] = hi[0] = z[0] + 1e-3  # moves the optimum; still feasible?
    result = linprog(g, A_eq=E, b_eq=f, bounds=list(zip(lo, hi, strict=True)), method="highs")
    if result.status != 0:
        pytest.skip("the fixed value made this program infeasible")
    for sign in (1.0, -1.0):
        solver = lp_solver(False)
        cost = g.copy()
        cost[0] = sign * 10.0
        optimum = highs(cost, E, f, lo, hi)
        vertex = solver.adopt(optimum.x, cost, E, f, lo, hi)
        assert vertex is not None and vertex[0] == lo[0]
        assert cost @ vertex == pytest.approx(optimum.fun, abs=1e-9)
