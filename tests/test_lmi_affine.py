"""Tests of synth.lmi_affine: a statement evaluated into affine maps equals its numpy evaluation.

Reference: synth.lmi's numpy route (`lmi.evaluate`) on the same written-once statements, at
random points; the compiled cvxpy program solves to the optimum of the atom-by-atom program.
"""
from __future__ import annotations

import numpy as np
import pytest

from problems import zerar
from problems.zerar_pdc import eq31_model
from synth import lmi, ts_dofc, ts_pdc
from synth.lmi_affine import Affine, AffineProgram, AffineRoute, difference

pytestmark = pytest.mark.filterwarnings("ignore:Solution may be inaccurate")


def _statements():
    spec = ts_dofc.parse_spec(zerar.case1_spec())
    fuzzy = ts_dofc.parse_spec({**zerar.case1_spec(), "lyapunov": "fuzzy", "membership_rate_bound": 0.5,
                                "relaxation": "polya", "polya_degree": 1})
    return [
        ("dofc", ts_dofc.statement(ts_dofc.lmis_of(spec), "variable"), {}),
        ("dofc fuzzy polya", ts_dofc.statement(ts_dofc.lmis_of(fuzzy), "variable"), {}),
        ("pdc min gamma", ts_pdc.min_gamma_statement(eq31_model(), "tuan"), {"alpha": 0.3}),
        ("pdc centred", ts_pdc.centred_statement(eq31_model(), "polya", True, 3), {"alpha": 0.0, "gamma": 2.0}),
    ]


@pytest.mark.parametrize("name, build, params", _statements(), ids=lambda x: x if isinstance(x, str) else "")
def test_affine_maps_equal_the_numpy_evaluation_at_random_points(name, build, params):
    route = AffineRoute(params)
    statement = build(route)
    rng = np.random.default_rng(7)
    for _ in range(3):
        v = rng.normal(size=route.width)
        expected = lmi.evaluate(build, route.values(v), params)
        for c in statement.constraints:
            d = difference(c, route.width)
            value = d.const + np.tensordot(v, d.coef, axes=1)
            reference = np.atleast_2d(expected[c.name])
            scale = max(1.0, float(np.abs(reference).max()))
            np.testing.assert_allclose(np.atleast_2d(value), reference, rtol=0, atol=1e-10 * scale, err_msg=c.name)


def test_products_of_two_unknowns_are_refused():
    route = AffineRoute()
    x, y = route.symmetric("X", 2), route.matrix("M", (2, 2))
    with pytest.raises(ValueError):
        x @ y
    with pytest.raises(ValueError):
        route.scalar("a") * route.scalar("b")
    assert isinstance(2.0 * x + np.eye(2), Affine)


def test_compiled_program_reaches_the_atom_routes_optimum():
    """min gamma of the PDC H-infinity program: the same optimum on both cvxpy statements."""
    build = ts_pdc.min_gamma_statement(eq31_model(), "tuan")
    affine = AffineProgram(build, "CLARABEL", objective=("gamma",), params={"alpha": 0.0}).solve()
    atoms = lmi.program("cvxpy", build, "CLARABEL").solve({"alpha": 0.0})
    assert affine.values is not None and atoms.values is not None
    assert affine.values["gamma"] == pytest.approx(atoms.values["gamma"], rel=1e-5)
