"""Inequalities written once (synth.lmi): the numpy evaluation of a statement equals the matrix the
solver itself constrained, at the solver's solution, on both routes; the algebra agrees across
routes; the proof threshold is one definition."""
from __future__ import annotations

import numpy as np
import pytest

from problems.catalog import resolve
from reference import assert_numpy_equals_solver
from synth import lmi, proof, riccati
from synth.backends import SolveOptions, check_backend
from synth.pipeline import normalise


def _spec():
    return normalise(resolve("hinf-sf-4state")[1]).spec


@pytest.mark.parametrize("backend", ["cvxpy", "picos"])
@pytest.mark.parametrize("gamma_fixed", [None, 1.34])
def test_numpy_evaluation_equals_the_solvers_constraint_matrix(backend, gamma_fixed):
    spec = _spec()
    solver = check_backend(SolveOptions(backend), riccati.KIND.backends, riccati.KIND.name)
    build = riccati.statement(spec, gamma_fixed, None if gamma_fixed is None else 100.0)
    program = lmi.program(backend, build, solver)
    solution = program.solve()
    assert solution.values is not None and solution.report.status == "optimal"
    assert_numpy_equals_solver(program, build, solution.values, backend)


def test_algebra_agrees_across_routes():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(3, 3)), rng.normal(size=(3, 2))

    def expression(r, x):
        return r.block([[r.he(r.mm(a, x)), r.mm(x, b)], [r.t(r.mm(x, b)), -2.0 * r.eye(2)]])

    x_value = rng.normal(size=(3, 3))
    x_value = x_value + x_value.T
    expected = np.block([[a @ x_value + (a @ x_value).T, x_value @ b], [(x_value @ b).T, -2 * np.eye(2)]])
    assert np.allclose(expression(lmi.NumpyRoute({"X": x_value}), lmi.NumpyRoute({"X": x_value}).symmetric("X", 3)),
                       expected)
    import cvxpy as cp
    import picos
    x_cp = cp.Variable((3, 3), symmetric=True)
    x_cp.value = x_value
    assert np.allclose(expression(lmi.CvxpyRoute(), x_cp).value, expected)
    x_pc = picos.SymmetricVariable("X", 3)
    x_pc.value = x_value
    assert np.allclose(np.array(expression(lmi.PicosRoute({}), x_pc).value), expected)


def test_picos_matmul_is_not_kronecker():
    import picos
    route = lmi.PicosRoute({})
    x = picos.RealVariable("X", (2, 2))
    x.value = np.arange(4.0).reshape(2, 2)
    a = np.array([[1.0, 2.0], [3.0, 4.0]])
    assert np.array(route.mm(a, x).value).shape == (2, 2)
    assert np.allclose(np.array(route.mm(a, x).value), a @ np.arange(4.0).reshape(2, 2))


def test_one_proof_threshold():
    m = -np.eye(3)
    assert proof.negative_definite("m", m).value == pytest.approx(-1.0 + proof.PROOF_RTOL)
    tiny = np.diag([-1e-17, -1.0])        # below LAPACK's accuracy on this scale: not a proof
    assert proof.negative_definite("tiny", tiny).value > 0
    assert proof.negative_definite("nan", np.array([[np.nan]])).value == np.inf
    assert not proof.Proof({}).proven                       # nothing checked is nothing proven
    p = proof.Proof.of([proof.at_most("a", 1.0, 2.0), proof.negative_definite("b", m)])
    assert p.proven and p.margin == pytest.approx(-1.0 + proof.PROOF_RTOL) and p.worst() == "b"
    assert proof.at_most("edge", 2.0, 2.0).value == 0.0 and proof.at_most("edge", 2.0, 2.0, slack=1e-9).value < 0
