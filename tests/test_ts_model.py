"""The T-S model layer: validation names fields, memberships form a partition of unity, and the
sector-nonlinearity model reproduces the plant's matrices exactly (Zerar eq. 31)."""
import numpy as np
import pytest

from synth.errors import SpecError
from synth.ts_model import (PREMISE_FUNCTIONS, Premise, model_to_dict, parse_model,
                            premise_on_region, sector_model)


def zerar_eq31_matrices(x):
    """A(x), B(x), C of Zerar eq. 31, typed from the paper (independent of the model layer)."""
    s2 = np.sin(x[0]) ** 2
    return (np.array([[s2, 3.0], [1.0, 1.0]]), np.array([[1.0 + s2], [1.0]]), np.array([[1.0, 0.0]]))


def zerar_model():
    z1 = Premise("z1", "sin2", state=0, min=0.0, max=1.0)
    return sector_model({"A": [[0, 3], [1, 1]], "B": [[1], [1]], "C": [[1, 0]]},
                        [{"A": [[1, 0], [0, 0]], "B": [[1], [0]]}], [z1])


def test_rule_order_is_vertex_where_membership_is_one():
    model = zerar_model()
    # Rule 0 is z1 = max = 1 (sin^2 x1 = 1): A = [[1, 3], [1, 1]], B = [2, 1]' -- the paper's
    # A_2, B_2 (eq. 36 numbers its rules the other way round).
    np.testing.assert_array_equal(model.rules[0].A, [[1, 3], [1, 1]])
    np.testing.assert_array_equal(model.rules[0].B, [[2], [1]])
    np.testing.assert_array_equal(model.rules[1].A, [[0, 3], [1, 1]])
    np.testing.assert_array_equal(model.rules[1].B, [[1], [1]])
    np.testing.assert_allclose(model.memberships(np.array([np.pi / 2, 0.3])), [1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(model.memberships(np.array([0.0, 0.3])), [0.0, 1.0], atol=1e-15)


def test_sector_model_reproduces_eq31_at_random_states():
    model = zerar_model()
    rng = np.random.default_rng(7)
    for x in rng.uniform(-10, 10, size=(200, 2)):
        a, b, c = zerar_eq31_matrices(x)
        np.testing.assert_allclose(model.a(x), a, atol=1e-14)
        np.testing.assert_allclose(model.b(x), b, atol=1e-14)
        np.testing.assert_allclose(model.c(x), c, atol=1e-14)


def test_two_premises_memberships_sum_to_one_and_blend_exactly():
    # xdot1 = -x1 + sin(x1) x2 ... : A(x) = A0 + sin(x1) A1 + x2^2 A2 on |x2| <= 2.
    a0 = np.array([[-1.0, 0.0], [0.5, -2.0]])
    a1 = np.array([[0.0, 1.0], [0.0, 0.0]])
    a2 = np.array([[0.0, 0.0], [-0.3, 0.0]])
    b0 = np.array([[0.0], [1.0]])
    bounds = np.array([[-3.0, 3.0], [-2.0, 2.0]])
    z1 = premise_on_region("z1", "sin", 0, (-3.0, 3.0))
    z2 = premise_on_region("z2", "square", 1, (-2.0, 2.0))
    assert z2.min == pytest.approx(0.0, abs=1e-6) and z2.max == pytest.approx(4.0)
    model = sector_model({"A": a0, "B": b0, "C": [[1, 0]]}, [{"A": a1}, {"A": a2}], [z1, z2], bounds)
    assert model.n_rules == 4
    # rule 1 = bits (0, 1): z1 at max, z2 at min
    np.testing.assert_allclose(model.rules[1].A, a0 + z1.max * a1 + z2.min * a2)
    rng = np.random.default_rng(3)
    for x in rng.uniform(bounds[:, 0], bounds[:, 1], size=(200, 2)):
        h = model.memberships(x)
        assert np.all(h >= 0) and abs(h.sum() - 1) < 1e-14
        np.testing.assert_allclose(model.a(x), a0 + np.sin(x[0]) * a1 + x[1] ** 2 * a2, atol=1e-13)
    # round trip through the JSON form
    again = parse_model(model_to_dict(model))
    np.testing.assert_allclose(again.a(np.array([0.3, -1.2])), model.a(np.array([0.3, -1.2])))


def test_every_library_function_is_finite_and_within_its_global_range():
    grid = np.linspace(-30, 30, 6001)
    for name, function in PREMISE_FUNCTIONS.items():
        values = function.evaluate(grid)
        assert np.all(np.isfinite(values)), name
        if function.global_range is not None:
            lo, hi = function.global_range
            assert values.min() >= lo - 1e-12 and values.max() <= hi + 1e-12, name
    assert PREMISE_FUNCTIONS["sinc"].evaluate(np.array([0.0]))[0] == 1.0


def _raw():
    return model_to_dict(zerar_model())


@pytest.mark.parametrize("mutate, field", [
    (lambda r: r["rules"][1].update(B=[[1, 2], [3, 4]]), "model.rules[1].B"),
    (lambda r: r["rules"][0].update(A=[[1, 2, 3], [1, 2, 3]]), "model.rules[0].A"),
    (lambda r: r["rules"][1]["A"][0].__setitem__(0, float("nan")), "model.rules[1].A[0][0]"),
    (lambda r: r["rules"].pop(), "model.rules"),
    (lambda r: r["rules"][0].update(B1=[[1], [0]]), "model.rules[1].B1"),
    (lambda r: r["rules"][0].update(E=[[1]]), "model.rules[0].E"),
    (lambda r: r["premises"][0].update(function="sinh"), "model.premises[0].function"),
    (lambda r: r["premises"][0].update(max=0.5), "model.premises[0].max"),
    (lambda r: r["premises"][0].update(min=0.2), "model.premises[0].min"),
    (lambda r: r["premises"][0].update(min=1.0), "model.premises[0].max"),
    (lambda r: r["premises"][0].update(state=2), "model.premises[0].state"),
    (lambda r: r["premises"][0].update(function="identity"), "model.premises[0].function"),
    (lambda r: r.update(state_bounds=[[-1, 1]]), "model.state_bounds"),
    (lambda r: r.update(state_bounds=[[1, -1], [0, 1]]), "model.state_bounds[0]"),
])
def test_validation_errors_name_the_field(mutate, field):
    raw = _raw()
    mutate(raw)
    with pytest.raises(SpecError) as err:
        parse_model(raw)
    assert err.value.field == field


def test_state_bounds_make_an_unbounded_premise_valid_and_are_checked():
    raw = _raw()
    raw["premises"][0].update(function="identity", min=-1.0, max=1.0)
    raw["state_bounds"] = [[-1.0, 1.0], [-5.0, 5.0]]
    model = parse_model(raw)
    np.testing.assert_allclose(model.memberships(np.array([0.5, 0.0])), [0.75, 0.25])
    raw["state_bounds"] = [[-1.5, 1.0], [-5.0, 5.0]]
    with pytest.raises(SpecError) as err:
        parse_model(raw)
    assert err.value.field == "model.premises[0].min"


def test_membership_rates_match_finite_differences_and_rate_vertices_are_the_polytopes():
    from synth.ts_model import membership_rate_vertices, membership_rates, premise_slope
    model = zerar_model()
    x, xdot, dt = np.array([0.7, -0.2]), np.array([1.3, 0.4]), 1e-7
    numeric = (model.memberships(x + dt * xdot) - model.memberships(x - dt * xdot)) / (2 * dt)
    np.testing.assert_allclose(membership_rates(model, x, xdot), numeric, rtol=1e-6, atol=1e-9)
    # |d/dx sin^2 x| = |sin 2x| <= min(1, 2 |x|)
    slope = premise_slope(model.premises[0])
    assert slope.bound(0.1) == pytest.approx(0.2) and slope.bound(3.0) == 1.0
    assert set(membership_rate_vertices(2, 0.5)) == {(0.5, -0.5), (-0.5, 0.5)}
    for r in (3, 4):
        vertices = membership_rate_vertices(r, 1.0)
        assert all(abs(sum(v)) < 1e-12 and max(map(abs, v)) <= 1.0 + 1e-12 for v in vertices)
        # every vertex has at most one coordinate strictly inside (-1, 1)
        assert all(sum(abs(abs(c) - 1.0) > 1e-12 for c in v) <= 1 for v in vertices)
