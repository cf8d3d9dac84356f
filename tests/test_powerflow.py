"""The MATPOWER reader and the Newton-Raphson power flow, against PYPOWER (and pandapower).

Reference values come from PYPOWER's runpf (MATPOWER's Python port) run on the SAME data: the
case dict is built from our MatpowerCase arrays, never from PYPOWER's bundled cases. Both sides
solve to 1e-10 pu so the comparison tolerances (the required 1e-6 pu, 1e-5 deg, 1e-4 MW) measure
the implementations, not the stopping rules.
"""
from __future__ import annotations

import inspect
import json
import warnings

import numpy as np
import pytest
import scipy.sparse as sp

from synth.errors import SpecError
from synth.grid.admittance import build_admittance, dybus_dx, with_branch_reactance
from synth.grid.cases import DATA_DIR, load_case, shipped_cases
from synth.grid.jacobian import dsbus_dv, newton_jacobian, power_mismatch
from synth.grid.matpower import (BR_B, BR_STATUS, BR_X, BS, GEN_STATUS, GS, PD, QD, QMAX, QMIN,
                                 pandapower_equivalent, parse_case, to_ppc)
from synth.grid.network import grid_from_case
from synth.grid.powerflow import PowerFlowNotConverged, make_sbus, solve_power_flow

pypower_api = pytest.importorskip("pypower.api")
TOL_PU = 1e-10
CASES = shipped_cases()


def _pypower_options(**extra):
    return pypower_api.ppoption(VERBOSE=0, OUT_ALL=0, PF_TOL=TOL_PU, PF_MAX_IT=30, **extra)


def _pypower_case(case) -> dict:
    """The PYPOWER case dict of our data. PYPOWER's pfsoln turns infinite Q limits into NaN
    (inf - inf in its proportional split; MATPOWER replaces them by a proxy): a finite stand-in
    far beyond any output gives the same Q and changes no limit decision."""
    ppc = to_ppc(case)
    q_limits = ppc["gen"][:, [QMAX, QMIN]]
    q_limits[np.isinf(q_limits)] = np.sign(q_limits[np.isinf(q_limits)]) * 1e9
    ppc["gen"][:, [QMAX, QMIN]] = q_limits
    return ppc


def _runpf(ppc, **extra):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        result, success = pypower_api.runpf(ppc, _pypower_options(**extra))
    assert success == 1
    return result


@pytest.fixture(scope="module")
def runpf_with_q_limits():
    """PYPOWER 5.1's runpf with ENFORCE_Q_LIMS, its Q-limit loop repaired.

    As released, that loop cannot run under numpy 2: it indexes arrays with float bus numbers
    (IndexError), tests `a == PV | b == REF` without brackets, accepts an infeasibility verdict
    when EITHER the counts OR the lists match, and writes the index list `pv` into BUS_TYPE.
    The five lines are replaced by MATPOWER 8.1's runpf.m logic; the rest (turning limited
    generators into negative loads, newtonpf, pfsoln) is PYPOWER's own, independent of ours.
    """
    import pypower.runpf as module
    source = inspect.getsource(module)
    repairs = [
        ("(bus[gen[:, GEN_BUS], BUS_TYPE] == PV | \n"
         "                                      bus[gen[:, GEN_BUS], BUS_TYPE] == REF))",
         "((bus[gen[:, GEN_BUS].astype(int), BUS_TYPE] == PV) | "
         "(bus[gen[:, GEN_BUS].astype(int), BUS_TYPE] == REF)))"),
        ("if len(infeas) == len(remaining) or all(infeas == remaining):",
         "if len(infeas) == len(remaining) and all(infeas == remaining) and "
         "(len(mx) == 0 or len(mn) == 0):"),
        ("any(bus[gen[mx, GEN_BUS], BUS_TYPE] == REF)",
         "any(bus[gen[mx, GEN_BUS].astype(int), BUS_TYPE] == REF)"),
        ("bus[pv, BUS_TYPE] = pv", "bus[pv, BUS_TYPE] = PV"),
        ("bi = gen[limited[i], GEN_BUS]  ", "bi = gen[limited[i], GEN_BUS].astype(int)  "),
    ]
    for old, new in repairs:
        assert source.count(old) == 1, f"PYPOWER's runpf changed; cannot repair {old!r}"
        source = source.replace(old, new)
    namespace = dict(module.__dict__)
    exec(compile(source, module.__file__, "exec"), namespace)

    def run(ppc):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            result, success = namespace["runpf"](ppc, _pypower_options(ENFORCE_Q_LIMS=1))
        assert success == 1
        return result
    return run


def _pypower_losses_mw(result) -> float:
    # PF + PT summed over branches: the series losses (line charging is lossless)
    return float((result["branch"][:, 13] + result["branch"][:, 15]).sum())


def _assert_agrees(ours, reference):
    np.testing.assert_allclose(ours.vm_pu, reference["bus"][:, 7], rtol=0, atol=1e-6)
    np.testing.assert_allclose(ours.va_deg, reference["bus"][:, 8], rtol=0, atol=1e-5)
    assert abs(ours.losses_mw - _pypower_losses_mw(reference)) < 1e-4


# --- agreement with PYPOWER on every shipped case ---------------------------------------------
@pytest.mark.parametrize("name", CASES)
def test_newton_raphson_agrees_with_pypower_runpf(name):
    case = load_case(name)
    reference = _runpf(_pypower_case(case))
    ours = solve_power_flow(grid_from_case(case), tol_pu=TOL_PU)
    assert ours.converged and ours.max_mismatch_pu <= TOL_PU
    _assert_agrees(ours, reference)
    base = case.base_mva
    np.testing.assert_allclose(ours.pg_pu * base, reference["gen"][:, 1], atol=1e-5)
    np.testing.assert_allclose(ours.qg_pu * base, reference["gen"][:, 2], atol=1e-5)
    np.testing.assert_allclose(ours.branch_pf_mw, reference["branch"][:, 13], atol=1e-5)
    np.testing.assert_allclose(ours.branch_qt_mvar, reference["branch"][:, 16], atol=1e-5)


@pytest.mark.parametrize("name", CASES)
def test_q_limit_switching_agrees_with_runpf(name, runpf_with_q_limits):
    case = load_case(name)
    reference = runpf_with_q_limits(_pypower_case(case))
    ours = solve_power_flow(grid_from_case(case), tol_pu=TOL_PU, enforce_q_limits=True)
    _assert_agrees(ours, reference)
    np.testing.assert_allclose(ours.qg_pu * case.base_mva, reference["gen"][:, 2], atol=1e-5)
    # every generator ends inside its limits (tolerance as MATPOWER's, 5e-6 MVA)
    qg_mvar = ours.qg_pu * case.base_mva
    assert np.all(qg_mvar <= case.gen[:, QMAX] + 1e-5) and np.all(qg_mvar >= case.gen[:, QMIN] - 1e-5)


def test_q_limits_bind_where_expected():
    """case14: the slack generator exceeds Qmin without limits; with limits it is held there, bus
    1 turns PQ, bus 2 becomes the slack, and bus 1's angle stays at the case's 0 deg."""
    case = load_case("case14")
    grid = grid_from_case(case)
    free = solve_power_flow(grid)
    assert free.qg_pu[0] * case.base_mva < case.gen[0, QMIN]
    limited = solve_power_flow(grid, enforce_q_limits=True)
    assert 0 in limited.q_limited_gens
    assert limited.qg_pu[0] * case.base_mva == pytest.approx(case.gen[0, QMIN])
    assert limited.va_deg[0] == pytest.approx(0.0, abs=1e-12)
    assert grid.bus_ids[limited.ref[0]] == 2


def test_elements_out_of_service_and_shared_generator_bus_agree_with_runpf():
    """Branch and generator status, two generators on one bus (Q shared by range), bus shunts."""
    case = load_case("case30")
    gen = np.vstack([case.gen, case.gen[1]])          # a second unit at gen 2's bus
    gen[-1, [QMAX, QMIN]] = [20.0, -5.0]
    gen[3, GEN_STATUS] = 0                            # one unit off: its bus loses voltage control
    branch = case.branch.copy()
    branch[[5, 17], BR_STATUS] = 0
    bus = case.bus.copy()
    bus[7, [GS, BS]] = [3.0, 12.0]
    modified = type(case)(name="case30-mod", base_mva=case.base_mva, bus=bus, gen=gen,
                          branch=branch, source="test")
    reference = _runpf(_pypower_case(modified))
    ours = solve_power_flow(grid_from_case(modified), tol_pu=TOL_PU)
    _assert_agrees(ours, reference)
    np.testing.assert_allclose(ours.qg_pu * case.base_mva, reference["gen"][:, 2], atol=1e-5)
    assert ours.qg_pu[3] == 0 and ours.pg_pu[3] == 0
    assert ours.branch_pf_mw[5] == 0 and ours.branch_loss_mw[17] == 0


def test_pandapower_reproduces_case300_in_equivalent_form():
    """pandapower's runpp on our data (in the form its converter needs) gives our solution."""
    pandapower = pytest.importorskip("pandapower")
    from pandapower.converter.pypower import from_ppc
    import logging
    logging.getLogger("pandapower").setLevel(logging.ERROR)
    case = load_case("case300")
    equivalent = pandapower_equivalent(case)
    ours = solve_power_flow(grid_from_case(case), tol_pu=TOL_PU)
    # the rewrite is exact: our own solver sees no difference either
    again = solve_power_flow(grid_from_case(equivalent), tol_pu=TOL_PU)
    assert abs(again.losses_mw - ours.losses_mw) < 1e-9
    net = from_ppc(to_ppc(equivalent), f_hz=60, validate_conversion=False)
    pandapower.runpp(net, tolerance_mva=TOL_PU, calculate_voltage_angles=True, trafo_model="pi")
    np.testing.assert_allclose(net.res_bus.vm_pu.values, ours.vm_pu, atol=1e-6)
    np.testing.assert_allclose(net.res_bus.va_degree.values, ours.va_deg, atol=1e-5)
    pandapower_losses = (net.res_line.pl_mw.sum() + net.res_trafo.pl_mw.sum()
                         + net.res_impedance.pl_mw.sum())
    assert abs(pandapower_losses - ours.losses_mw) < 1e-4


# --- physics of every solution ----------------------------------------------------------------
@pytest.mark.parametrize("name", CASES)
def test_losses_equal_net_injection(name):
    """Series losses = generation - load - shunt consumption (P); for Q, plus the charging."""
    case = load_case(name)
    grid = grid_from_case(case)
    result = solve_power_flow(grid, tol_pu=TOL_PU)
    base = case.base_mva
    vm2 = result.vm_pu ** 2
    net_p = result.pg_pu.sum() * base - case.bus[:, PD].sum() - (case.bus[:, GS] * vm2).sum()
    assert result.losses_mw == pytest.approx(net_p, abs=1e-6)
    tap = np.where(case.branch[:, 8] == 0, 1.0, case.branch[:, 8])
    on = case.branch[:, BR_STATUS] > 0
    charging_mvar = (case.branch[on, BR_B] / 2 * (vm2[grid.from_bus[on]] / tap[on] ** 2
                                                  + vm2[grid.to_bus[on]])).sum() * base
    net_q = (result.qg_pu.sum() * base - case.bus[:, QD].sum() + (case.bus[:, BS] * vm2).sum()
             + charging_mvar)
    assert result.losses_mvar == pytest.approx(net_q, abs=1e-6)
    assert result.losses_mw == pytest.approx(result.branch_loss_mw.sum())
    # the mismatch at the returned voltages is what the solver reported
    adm = build_admittance(grid)
    mismatch = power_mismatch(adm.ybus, result.v, make_sbus(grid, pg_pu=result.pg_pu, qg_pu=result.qg_pu))
    assert np.max(np.abs(mismatch)) < 1e-8


@pytest.mark.parametrize("tol_pu", [1e-4, 1e-8])
@pytest.mark.parametrize("flat_start", [False, True])
def test_iterations_and_mismatch_as_pypower_newtonpf(tol_pu, flat_start):
    """Same start, same stopping rule -> the same number of Newton steps as PYPOWER's newtonpf
    (case57: 2/3 steps from the case's voltages, 3/4 from a flat start, at 1e-4/1e-8)."""
    from pypower.newtonpf import newtonpf
    grid = grid_from_case(load_case("case57"))
    vm0 = np.ones(grid.n_bus) if flat_start else grid.vm0_pu
    va0 = np.zeros(grid.n_bus) if flat_start else grid.va0_rad
    result = solve_power_flow(grid, tol_pu=tol_pu, vm0_pu=vm0, va0_rad=va0)
    v0 = vm0 * np.exp(1j * va0)
    v0[grid.gen_bus] = grid.vg_pu * np.exp(1j * va0[grid.gen_bus])   # set-points at PV/slack
    _, success, iterations = newtonpf(build_admittance(grid).ybus, make_sbus(grid), v0, grid.ref,
                                      grid.pv, grid.pq, pypower_api.ppoption(VERBOSE=0, PF_TOL=tol_pu))
    assert success and result.iterations == iterations
    assert result.max_mismatch_pu < tol_pu
    assert result.iterations == {(False, 1e-4): 2, (True, 1e-4): 3, (False, 1e-8): 3,
                                 (True, 1e-8): 4}[(flat_start, tol_pu)]


def test_result_as_json():
    result = solve_power_flow(grid_from_case(load_case("case57")))
    assert result.solve_s > 0
    payload = json.loads(json.dumps(result.to_dict()))
    assert set(payload) >= {"losses_mw", "losses_mvar", "iterations", "max_mismatch_pu", "solve_s", "buses"}
    assert payload["buses"][0] == {"bus": 1, "vm_pu": pytest.approx(1.04), "va_deg": pytest.approx(0.0)}
    assert len(payload["buses"]) == 57


def test_not_converged_names_iterations_and_mismatch():
    grid = grid_from_case(load_case("case300"))
    with pytest.raises(PowerFlowNotConverged) as caught:
        solve_power_flow(grid, max_iter=1, vm0_pu=np.ones(grid.n_bus), va0_rad=np.zeros(grid.n_bus))
    assert caught.value.iterations == 1 and caught.value.max_mismatch_pu > 1e-8
    result = solve_power_flow(grid, max_iter=1, raise_on_failure=False)
    assert not result.converged and result.iterations == 1


@pytest.mark.parametrize("name", ["case14", "case57", "case118", "case300"])
def test_damped_newton_takes_full_steps_to_the_same_solution(name):
    """Where Newton converges with full steps, the line search accepts every full step: the same
    iterations and the same solution (the damping only acts away from a solution)."""
    from synth.grid.powerflow import initial_voltage, newton_raphson
    grid = grid_from_case(load_case(name))
    adm = build_admittance(grid)
    sbus = make_sbus(grid)
    v0 = initial_voltage(grid, grid.vm0_pu, grid.va0_rad, grid.pq)
    full = newton_raphson(adm.ybus, sbus, v0, grid.ref, grid.pv, grid.pq, tol_pu=1e-10, max_iter=20)
    damped = newton_raphson(adm.ybus, sbus, v0, grid.ref, grid.pv, grid.pq, tol_pu=1e-10, max_iter=20,
                            line_search=True)
    assert full.converged and damped.converged
    assert damped.iterations == full.iterations
    np.testing.assert_allclose(damped.v, full.v, rtol=0, atol=1e-12)


@pytest.mark.parametrize(("name", "scale"), [("case14", 5.0), ("case14", 8.0), ("case57", 3.0), ("case57", 6.0)])
def test_damped_newton_stalls_in_a_few_steps_beyond_the_loadability_limit(name, scale):
    """With every load and generation scaled past the nose of the P-V curve there is no
    solution: full Newton steps wander for all 20 iterations at mismatches of 1e1-1e4 pu; the
    damped method stops as "stalled" with a mismatch no larger than where it started."""
    from synth.grid.powerflow import initial_voltage, newton_raphson
    grid = grid_from_case(load_case(name))
    adm = build_admittance(grid)
    sbus = make_sbus(grid, pd_pu=grid.pd_pu * scale, qd_pu=grid.qd_pu * scale, pg_pu=grid.pg_pu * scale)
    v0 = initial_voltage(grid, grid.vm0_pu, grid.va0_rad, grid.pq)
    start = np.abs(power_mismatch(adm.ybus, v0, sbus))
    start_pu = max(start[np.r_[grid.pv, grid.pq]].max(), start[grid.pq].max())
    full = newton_raphson(adm.ybus, sbus, v0, grid.ref, grid.pv, grid.pq, tol_pu=1e-10, max_iter=20)
    damped = newton_raphson(adm.ybus, sbus, v0, grid.ref, grid.pv, grid.pq, tol_pu=1e-10, max_iter=20,
                            line_search=True)
    assert not full.converged and full.iterations == 20
    assert not damped.converged and damped.reason.startswith("stalled")
    assert damped.iterations < 20 and damped.max_mismatch_pu <= start_pu


# --- derivatives ------------------------------------------------------------------------------
def test_dsbus_dv_and_jacobian_match_pypower_and_finite_differences():
    from pypower.dSbus_dV import dSbus_dV
    grid = grid_from_case(load_case("case118"))
    adm = build_admittance(grid)
    rng = np.random.default_rng(5)
    v = (1 + 0.05 * rng.standard_normal(grid.n_bus)) * np.exp(1j * 0.2 * rng.standard_normal(grid.n_bus))
    d_va, d_vm = dsbus_dv(adm.ybus, v)
    ref_vm, ref_va = dSbus_dV(adm.ybus, v)
    np.testing.assert_allclose(d_va.toarray(), ref_va.toarray(), atol=1e-10)
    np.testing.assert_allclose(d_vm.toarray(), ref_vm.toarray(), atol=1e-10)
    pvpq, pq = np.r_[grid.pv, grid.pq], grid.pq
    jac = newton_jacobian(adm.ybus, v, pvpq, pq)
    assert sp.isspmatrix_csr(jac) and jac.shape == (pvpq.size + pq.size,) * 2
    sbus = make_sbus(grid)

    def f(x):
        va, vm = np.angle(v).copy(), np.abs(v).copy()
        va[pvpq] = x[:pvpq.size]
        vm[pq] = x[pvpq.size:]
        mis = power_mismatch(adm.ybus, vm * np.exp(1j * va), sbus)
        return np.r_[mis.real[pvpq], mis.imag[pq]]
    x0 = np.r_[np.angle(v)[pvpq], np.abs(v)[pq]]
    step = 1e-7
    for column in (0, 7, pvpq.size, pvpq.size + 40, x0.size - 1):
        dx = np.zeros_like(x0)
        dx[column] = step
        numeric = (f(x0 + dx) - f(x0 - dx)) / (2 * step)
        np.testing.assert_allclose(jac[:, column].toarray().ravel(), numeric, atol=1e-5)


@pytest.mark.parametrize("name", ["case300", "case2869pegase"])
def test_jacobian_pattern_assembles_j_in_csr_and_csc_for_every_classification(name):
    """The pattern's CSR and CSC orders (two O(nnz) sorts, not lexsort) assemble exactly the
    blocks [Re dS/dtheta, Re dS/d|V|; Im dS/dtheta, Im dS/d|V|] of dsbus_dv sliced by scipy,
    for the case's classification and for ones with PV buses turned PQ, as Q limits do."""
    from synth.grid.jacobian import _jacobian_pattern, sorted_csr
    grid = grid_from_case(load_case(name))
    ybus = sorted_csr(build_admittance(grid).ybus)
    rng = np.random.default_rng(3)
    v = (1 + 0.05 * rng.standard_normal(grid.n_bus)) * np.exp(1j * 0.2 * rng.standard_normal(grid.n_bus))
    d_va, d_vm = dsbus_dv(ybus, v)
    for turned in (0, 1, grid.pv.size // 3):
        moved = rng.choice(grid.pv, size=turned, replace=False)
        pv, pq = np.setdiff1d(grid.pv, moved), np.sort(np.r_[grid.pq, moved])
        pvpq = np.r_[pv, pq]
        expected = sp.bmat([[d_va[pvpq][:, pvpq].real, d_vm[pvpq][:, pq].real],
                            [d_va[pq][:, pvpq].imag, d_vm[pq][:, pq].imag]], format="csr")
        expected.sort_indices()
        pattern = _jacobian_pattern(ybus, pvpq, pq)
        csr = pattern.matrix(ybus, v)
        assert csr.has_sorted_indices
        assert np.array_equal(csr.indptr, expected.indptr) and np.array_equal(csr.indices, expected.indices)
        assert np.array_equal(csr.data, expected.data)
        csc = sp.csc_matrix((pattern.values(ybus, v, pattern.source_csc), pattern.j_rows[pattern.csc_order],
                             pattern.csc_indptr), shape=csr.shape)
        assert csc.has_sorted_indices and (csc != csr).nnz == 0


@pytest.mark.parametrize("name", ["case57", "case300"])
def test_kept_jacobian_is_the_refined_lu_of_the_last_step_and_solves_like_a_fresh_one(name):
    """`keep_jacobian=True` returns the LU of the last Newton step refined against J at the
    solution (no factorisation after convergence): J x = b and J^T y = b agree with a fresh LU of
    J at the solution to rounding, also for a block of columns."""
    from synth.grid.jacobian import factorise_jacobian
    from synth.grid.powerflow import initial_voltage, newton_raphson
    grid = grid_from_case(load_case(name))
    adm = with_branch_reactance(build_admittance(grid), grid, 3, grid.x_pu[3] - 0.05)
    v0 = initial_voltage(grid, grid.vm0_pu, grid.va0_rad, grid.pq)
    newton = newton_raphson(adm.ybus, make_sbus(grid), v0, grid.ref, grid.pv, grid.pq, tol_pu=1e-10,
                            max_iter=20, keep_jacobian=True)
    pvpq, pq = np.r_[grid.pv, grid.pq], grid.pq
    assert newton.converged and newton.jacobian.exact is not None
    assert newton.jacobian.matches(newton.v, pvpq, pq)
    fresh = factorise_jacobian(adm.ybus, newton.v, pvpq, pq)
    rng = np.random.default_rng(3)
    b = rng.standard_normal((pvpq.size + pq.size, 3))
    for solve in ("solve", "solve_transposed"):
        kept, reference = getattr(newton.jacobian, solve)(b), getattr(fresh, solve)(b)
        np.testing.assert_allclose(kept, reference, rtol=0, atol=1e-11 * np.max(np.abs(reference)))
        np.testing.assert_allclose(getattr(newton.jacobian, solve)(b[:, 0]), reference[:, 0],
                                   rtol=0, atol=1e-11 * np.max(np.abs(reference)))


def test_klu_factor_solves_against_scipy_and_outlives_the_next_factorisation():
    """The Jacobian's LU (KLU through kvxopt): J x = b, J^T y = b and a block of columns against
    SciPy's own sparse solve on the same matrix; a factor keeps solving its own J after the
    cached pattern has been refilled with another voltage's values (the pattern's matrix is
    shared, the numeric factorisation is not)."""
    import scipy.sparse.linalg as spla

    from synth.grid.jacobian import factorise_jacobian
    grid = grid_from_case(load_case("case118"))
    adm = build_admittance(grid)
    pvpq, pq = np.r_[grid.pv, grid.pq], grid.pq
    base = solve_power_flow(grid)
    rng = np.random.default_rng(11)
    v_other = base.v * (1 + 0.02 * rng.standard_normal(grid.n_bus))
    first = factorise_jacobian(adm.ybus, base.v, pvpq, pq)
    second = factorise_jacobian(adm.ybus, v_other, pvpq, pq)
    for factor, v in ((first, base.v), (second, v_other)):
        jac = newton_jacobian(adm.ybus, v, pvpq, pq).tocsc()
        b = rng.standard_normal(jac.shape[0])
        block = rng.standard_normal((jac.shape[0], 7))
        np.testing.assert_allclose(factor.solve(b), spla.spsolve(jac, b), rtol=1e-9, atol=1e-11)
        np.testing.assert_allclose(factor.solve_transposed(b), spla.spsolve(jac.T.tocsc(), b), rtol=1e-9, atol=1e-11)
        np.testing.assert_allclose(jac @ factor.solve(block), block, atol=1e-10)
        assert factor.solve(b).shape == b.shape and factor.solve(block).shape == block.shape


@pytest.mark.parametrize(("name", "band_buses", "band", "outside"), [
    ("case57", 57, (0.94, 1.06), [31]), ("case2869pegase", 2860, (0.9, 1.1), [])])
def test_grid_keeps_the_case_voltage_limits(name, band_buses, band, outside):
    """VMIN, VMAX (bus columns 13, 12) per bus: one band on the IEEE cases, 0.9-1.1 pu at most
    PEGASE buses (0.7-1.3 at the rest). PEGASE 2869's own operating point lies inside them;
    case57's leaves them at bus 31 only (0.936 pu)."""
    grid = grid_from_case(load_case(name))
    in_band = (grid.vmin_pu == band[0]) & (grid.vmax_pu == band[1])
    assert in_band.sum() == band_buses
    assert np.all(grid.vmin_pu >= 0.7) and np.all(grid.vmax_pu <= 1.3)
    vm = np.abs(solve_power_flow(grid, tol_pu=1e-10).v)
    off = (vm < grid.vmin_pu) | (vm > grid.vmax_pu)
    assert grid.bus_ids[off].tolist() == outside


def test_klu_factor_reports_a_singular_jacobian():
    from synth.grid.jacobian import factorise_jacobian
    grid = grid_from_case(load_case("case57"))
    adm = build_admittance(grid)
    with pytest.raises(RuntimeError, match="singular"):
        factorise_jacobian(adm.ybus, np.zeros(grid.n_bus, dtype=complex) + 1e-300, np.r_[grid.pv, grid.pq], grid.pq)


def test_dybus_dx_matches_finite_difference():
    grid = grid_from_case(load_case("case57"))
    adm = build_admittance(grid)
    k = 20
    step = 1e-7
    x_plus, x_minus = grid.x_pu.copy(), grid.x_pu.copy()
    x_plus[k] += step
    x_minus[k] -= step
    numeric = (build_admittance(grid, x_plus).ybus - build_admittance(grid, x_minus).ybus) / (2 * step)
    np.testing.assert_allclose(dybus_dx(adm, grid, k).toarray(), numeric.toarray(), atol=1e-5)


# --- a changed series reactance (how a TCSC enters) -------------------------------------------
def test_reactance_override_equals_edited_case_data():
    case = load_case("case57")
    grid = grid_from_case(case)
    k = grid.find_branch(52, 53)
    x_new = grid.x_pu.copy()
    x_new[k] -= 0.1
    by_override = solve_power_flow(grid, x_pu=x_new, tol_pu=TOL_PU)
    branch = case.branch.copy()
    branch[k, BR_X] -= 0.1
    edited = type(case)(name="edited", base_mva=case.base_mva, bus=case.bus, gen=case.gen,
                        branch=branch, source="test")
    by_data = solve_power_flow(grid_from_case(edited), tol_pu=TOL_PU)
    np.testing.assert_allclose(by_override.vm_pu, by_data.vm_pu, atol=1e-12)
    np.testing.assert_allclose(by_override.va_rad, by_data.va_rad, atol=1e-12)
    assert by_override.losses_mw == pytest.approx(by_data.losses_mw, abs=1e-9)
    reference = _runpf(_pypower_case(edited))
    _assert_agrees(by_override, reference)
    # the low-rank update builds the same matrices, and solves to the same point
    updated = with_branch_reactance(build_admittance(grid), grid, k, x_new[k])
    rebuilt = build_admittance(grid, x_new)
    for name in ("ybus", "yf", "yt"):
        assert abs(getattr(updated, name) - getattr(rebuilt, name)).max() < 1e-12
    by_update = solve_power_flow(grid, admittance=updated, tol_pu=TOL_PU)
    assert by_update.losses_mw == pytest.approx(by_data.losses_mw, abs=1e-9)


def test_reactance_override_is_checked():
    grid = grid_from_case(load_case("case14"))
    with pytest.raises(SpecError, match="x_pu"):
        build_admittance(grid, np.ones(3))
    bad = grid.x_pu.copy()
    bad[2] = np.nan
    with pytest.raises(SpecError, match="x_pu"):
        solve_power_flow(grid, x_pu=bad)
    with pytest.raises(SpecError, match="branch"):
        grid.find_branch(1, 14)


# --- the reader -------------------------------------------------------------------------------
def test_shipped_cases_have_the_published_sizes():
    sizes = {name: (c.n_bus, c.gen.shape[0], c.n_branch)
             for name, c in ((n, load_case(n)) for n in CASES)}
    assert sizes["case14"] == (14, 5, 20)
    assert sizes["case57"] == (57, 7, 80)
    assert sizes["case118"] == (118, 54, 186)
    assert sizes["case300"] == (300, 69, 411)
    assert sizes["case1354pegase"] == (1354, 260, 1991)


def test_reader_accepts_commas_continuations_and_comments():
    text = """function mpc = tiny
% a three-bus case written in every style the format allows
mpc.version = '2';
mpc.baseMVA = 100;   % system base
mpc.bus = [
    1, 3, 0, 0, 0, 0, 1, 1.02, 0, 230, 1, 1.1, 0.9;
    2  1  50 ...
       20 0 0 1 1 0 230 1 1.1 0.9
    3	2	30	10	0	5	1	1.01	0	230	1	1.1	0.9;  % a PV bus
];
mpc.gen = [ 1 0 0 100 -100 1.02 100 1 200 0; 3 30 0 50 -50 1.01 100 1 100 0 ];
mpc.branch = [
    1 2 0.01 0.1 0.02 0 0 0 0 0 1 -360 360;
    2 3 0.02 0.2 0.04 0 0 0 0.98 2 1 -360 360;
];
mpc.bus_name = { 'one'; 'two'; 'three' };
"""
    case = parse_case(text, name="tiny")
    assert case.bus.shape == (3, 13) and case.gen.shape == (2, 10) and case.branch.shape == (2, 13)
    assert case.bus[1, PD] == 50 and case.bus[1, QD] == 20 and case.bus[2, BS] == 5
    reference = _runpf(_pypower_case(case))
    _assert_agrees(solve_power_flow(grid_from_case(case), tol_pu=TOL_PU), reference)


def _case_text(replace_from: str, replace_to: str) -> str:
    text = (DATA_DIR / "case14.m").read_text()
    assert replace_from in text
    return text.replace(replace_from, replace_to, 1)


@pytest.mark.parametrize("old, new, field, reason", [
    ("mpc.bus = [", "mpc.busdata = [", "bus", "defines no mpc.bus"),
    ("\t1\t2\t0.01938", "\t1\t2\tabc", "branch[1]", "not a number"),
    ("\t1\t3\t0\t0\t0\t0\t1\t1.06\t0\t0\t1\t1.06\t0.94;",
     "\t1\t3\t0\t0\t0\t0\t1\t1.06\t0\t0\t1\t1.06;", "bus[2]", "row has 13 entries, row 1 has 12"),
    ("\t2\t40\t42.4", "\t99\t40\t42.4", "gen[2]", "bus 99"),
    ("\t14\t1\t14.9", "\t13\t1\t14.9", "bus[14]", "appears twice"),
    ("\t5\t1\t7.6", "\t5\t7\t7.6", "bus[5]", "bus type 7"),
    ("mpc.version = '2';", "mpc.version = '1';", "version", "only version 2"),
    ("mpc.baseMVA = 100;", "mpc.baseMVA = -100;", "baseMVA", "positive"),
    ("\t1\t2\t0.01938\t0.05917", "\t1\t2\t0\t0", "branch[1]", "r = x = 0"),
    ("\t1\t5\t0.05403", "\t5\t5\t0.05403", "branch[2]", "to itself"),
    ("\t1\t3\t0\t0\t0\t0\t1\t1.06\t0\t0\t1\t1.06\t0.94;",
     "\t1\t3\t0\t0\t0\t0\t1\t1.06\t0\t0\t1\t1.06\t1.2;", "bus[1]", "voltage limits"),
    ("\t1\t3\t0\t0\t0\t0\t1\t1.06\t0\t0\t1\t1.06\t0.94;",
     "\t1\t3\t0\t0\t0\t0\t1\t1.06\t0\t0\t1\t1.06\t-0.1;", "bus[1]", "voltage limits"),
    ("\t1\t3\t0\t0\t0\t0\t1\t1.06\t0\t0\t1\t1.06\t0.94;",
     "\t1\t3\t0\t0\t0\t0\t1\t1.06\t0\t0\t1\tInf\t0.94;", "bus[1]", "voltage limits"),
])
def test_reader_rejects_malformed_files_naming_the_row(tmp_path, old, new, field, reason):
    path = tmp_path / "broken.m"
    path.write_text(_case_text(old, new))
    with pytest.raises(SpecError) as caught:
        load_case(str(path))
    assert caught.value.field == field
    assert reason in caught.value.reason


def test_reader_rejects_unclosed_matrix_and_unknown_case(tmp_path):
    path = tmp_path / "cut.m"
    full = _case_text("mpc.gen = [", "mpc.gen = [")
    path.write_text(full[: full.index("mpc.gencost")].rsplit("];", 1)[0])
    with pytest.raises(SpecError) as caught:
        load_case(str(path))
    assert caught.value.field == "branch" and "never closes" in caught.value.reason
    with pytest.raises(SpecError, match="case57"):
        load_case("case5700")


def test_a_parsed_case_is_kept_by_its_text_and_each_caller_gets_its_own_arrays(tmp_path):
    first = load_case("case14")
    first.bus[1, PD] = 1e6                       # what one caller does to its arrays...
    again = load_case("case14")
    assert again.bus[1, PD] == 21.7              # ...the next caller never sees (case14.m, bus 2)
    assert again.sha256 == first.sha256 and again.bus is not first.bus
    path = tmp_path / "mine.m"
    path.write_text(_case_text("mpc.baseMVA = 100;", "mpc.baseMVA = 100;"))
    assert load_case(str(path)).base_mva == 100
    path.write_text(_case_text("mpc.baseMVA = 100;", "mpc.baseMVA = 50;"))
    edited = load_case(str(path))                # an edited file is parsed again
    assert edited.base_mva == 50 and edited.sha256 != first.sha256


# --- the command line (synth powerflow), through synth.powerflow_cli --------------------------
def _run_cli(argv, capsys):
    import argparse
    from synth import powerflow_cli
    parser = argparse.ArgumentParser(prog="synth")
    powerflow_cli.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    assert args.func(args) == 0
    return capsys.readouterr().out


def test_cli_json_report(capsys):
    report = json.loads(_run_cli(["powerflow", "case57", "--json"], capsys))
    assert set(report) >= {"losses_mw", "losses_mvar", "iterations", "max_mismatch_pu", "solve_s", "buses"}
    reference = _runpf(_pypower_case(load_case("case57")))
    assert report["losses_mw"] == pytest.approx(_pypower_losses_mw(reference), abs=1e-4)
    assert [b["bus"] for b in report["buses"]] == list(range(1, 58))
    np.testing.assert_allclose([b["vm_pu"] for b in report["buses"]], reference["bus"][:, 7], atol=1e-6)
    assert "losses" in _run_cli(["powerflow", str(load_case("case14").source)], capsys)


def test_cli_tcsc_is_a_series_reactance_change(capsys):
    """--tcsc 53-52@148 = the branch's x plus X_TCSC(148 deg), whichever way it is written."""
    from synth.tcsc.device import DEFAULT_X_C_PU, DEFAULT_X_L_PU, tcsc_reactance_pu
    report = json.loads(_run_cli(["powerflow", "case57", "--tcsc", "53-52@148", "--json"], capsys))
    device = report["tcsc"][0]
    assert (device["from_bus"], device["to_bus"]) == (52, 53)
    x_tcsc = tcsc_reactance_pu(148.0, DEFAULT_X_L_PU, DEFAULT_X_C_PU)
    assert device["x_tcsc_pu"] == pytest.approx(x_tcsc)
    grid = grid_from_case(load_case("case57"))
    x_pu = grid.x_pu.copy()
    x_pu[grid.find_branch(52, 53)] += x_tcsc
    direct = solve_power_flow(grid, x_pu=x_pu)
    assert report["losses_mw"] == pytest.approx(direct.losses_mw, abs=1e-9)


def test_cli_json_tables_agree_with_pypower_on_case118(capsys):
    """`synth powerflow case118 --json`: every bus, branch and generator row against PYPOWER's
    runpf on the same data, to 1e-6 (MW, Mvar, pu, deg); the per-branch losses against the
    series losses computed from PYPOWER's own voltages and end flows."""
    report = json.loads(_run_cli(["powerflow", "case118", "--json", "--tol", "1e-10"], capsys))
    case = load_case("case118")
    reference = _runpf(_pypower_case(case))
    bus, gen, branch = reference["bus"], reference["gen"], reference["branch"]
    rows = report["buses"]
    assert [r["bus"] for r in rows] == bus[:, 0].astype(int).tolist()
    np.testing.assert_allclose([r["vm_pu"] for r in rows], bus[:, 7], rtol=0, atol=1e-6)
    np.testing.assert_allclose([r["va_deg"] for r in rows], bus[:, 8], rtol=0, atol=1e-6)
    np.testing.assert_allclose([r["p_load_mw"] for r in rows], bus[:, PD], atol=1e-9)
    branches = report["branches"]
    assert len(branches) == branch.shape[0] == 186
    for name, column in (("p_from_mw", 13), ("q_from_mvar", 14), ("p_to_mw", 15), ("q_to_mvar", 16)):
        np.testing.assert_allclose([r[name] for r in branches], branch[:, column], rtol=0, atol=1e-6, err_msg=name)
    # series losses: P from the two end flows (the charging and an ideal transformer are
    # lossless); Q is the end flows plus the charging the line generates at its two ends
    np.testing.assert_allclose([r["loss_mw"] for r in branches], branch[:, 13] + branch[:, 15], rtol=0, atol=1e-6)
    vm = dict(zip(bus[:, 0].astype(int), bus[:, 7]))
    tap = np.where(branch[:, 8] == 0, 1.0, branch[:, 8])
    charging = branch[:, BR_B] / 2 * (np.array([vm[int(b)] for b in branch[:, 0]]) ** 2 / tap ** 2
                                      + np.array([vm[int(b)] for b in branch[:, 1]]) ** 2) * case.base_mva
    np.testing.assert_allclose([r["loss_mvar"] for r in branches], branch[:, 14] + branch[:, 16] + charging,
                               rtol=0, atol=1e-6)
    assert sum(r["loss_mw"] for r in branches) == pytest.approx(report["losses_mw"], abs=1e-9)
    generators = report["generators"]
    assert [g["bus"] for g in generators] == gen[:, 0].astype(int).tolist()
    np.testing.assert_allclose([g["p_mw"] for g in generators], gen[:, 1], rtol=0, atol=1e-6)
    np.testing.assert_allclose([g["q_mvar"] for g in generators], gen[:, 2], rtol=0, atol=1e-6)
    # each bus balances: generation - load - shunt = what leaves into its branches
    leaving = {r["bus"]: 0.0 for r in rows}
    for r in branches:
        leaving[r["from_bus"]] += r["p_from_mw"]
        leaving[r["to_bus"]] += r["p_to_mw"]
    for r in rows:
        assert r["p_gen_mw"] - r["p_load_mw"] - r["p_shunt_mw"] == pytest.approx(leaving[r["bus"]], abs=1e-6)


def test_cli_text_tables_and_summary(capsys):
    text = _run_cli(["powerflow", "case14"], capsys)
    assert "buses" in text and "branches" in text and "generators" in text
    assert "loss_mw" in text and "q_mvar" in text
    assert len(text.splitlines()) > 14 + 20 + 5
    short = _run_cli(["powerflow", "case14", "--summary"], capsys)
    assert "loss_mw" not in short and "losses 13.3933 MW" in short
    # infinite Q limits (PEGASE) are null in the JSON, which has no infinity
    report = json.loads(_run_cli(["powerflow", "case1354pegase", "--json"], capsys))
    assert any(g["q_max_mvar"] is None for g in report["generators"])


@pytest.mark.parametrize("argv, message", [
    (["--tcsc", "52-53@60"], r"firing angle 60 deg .* outside \[90, 180\] deg"),
    (["--tcsc", "52-53@200"], r"firing angle 200 deg .* outside \[90, 180\] deg"),
    (["--tcsc", "52-53@123.5932", "--x-l-pu", "0.1", "--x-c-pu", "0.3"],
     r"within 2 deg of the resonance of eq. 5 at 123.5932 deg"),
    (["--tcsc", "52-53@125", "--x-l-pu", "0.1", "--x-c-pu", "0.3"], r"within 2 deg of the resonance"),
])
def test_cli_refuses_firing_angles_out_of_range_or_near_resonance(argv, message):
    from synth.powerflow_cli import power_flow_report
    options = {"tcsc": [argv[1]]}
    if len(argv) > 2:
        options.update(x_l_pu=float(argv[3]), x_c_pu=float(argv[5]))
    with pytest.raises(SpecError, match=message) as caught:
        power_flow_report("case57", **options)
    assert caught.value.field == "tcsc"
    # an angle 2 deg away from the resonance is accepted
    if len(argv) > 2:
        assert power_flow_report("case57", tcsc=["52-53@126"], x_l_pu=0.1, x_c_pu=0.3)["converged"]


@pytest.mark.parametrize("text, message", [
    ("52-53", "FROM-TO@ALPHA_DEG"),
    ("52-53@abc", "not a number"),
    ("52-53@nan", "finite"),
    ("52:53@148", "FROM-TO@ALPHA_DEG"),
])
def test_cli_tcsc_option_errors(text, message):
    from synth.powerflow_cli import parse_tcsc
    with pytest.raises(SpecError, match=message) as caught:
        parse_tcsc(text)
    assert caught.value.field == "tcsc"


def test_cli_tcsc_on_a_missing_branch_or_bus():
    from synth.powerflow_cli import power_flow_report
    with pytest.raises(SpecError, match="no in-service branch between buses 1 and 57") as caught:
        power_flow_report("case57", tcsc=["1-57@148"])
    assert caught.value.field == "tcsc"
    with pytest.raises(SpecError, match="no bus numbered 99"):
        power_flow_report("case57", tcsc=["99-1@148"])
    with pytest.raises(SpecError, match="joined by 1 in-service branch"):
        power_flow_report("case57", tcsc=["52-53/2@148"])


def test_cli_tcsc_on_one_of_parallel_branches():
    """case57 has two branches 4-18 (transformers): /2 picks the second one, in file order."""
    from synth.powerflow_cli import power_flow_report
    grid = grid_from_case(load_case("case57"))
    first, second = grid.parallel_branches(4, 18)
    by_default = power_flow_report("case57", tcsc=["18-4@150"])["tcsc"][0]
    by_circuit = power_flow_report("case57", tcsc=["4-18/2@150"])["tcsc"][0]
    assert by_default["branch_index"] == first and by_default["parallel_branches"] == 2
    assert by_circuit["branch_index"] == second and by_circuit["circuit"] == 2


def test_isolated_bus_is_left_out_as_runpf_does():
    """A type-4 bus, its generator and its branches take no part (MATPOWER's ext2int)."""
    case = load_case("case14")
    bus = case.bus.copy()
    bus[7, 1] = 4                                    # bus 8: a leaf with a synchronous condenser
    isolated = type(case)(name="case14-iso", base_mva=case.base_mva, bus=bus, gen=case.gen,
                          branch=case.branch, source="test")
    grid = grid_from_case(isolated)
    assert 7 not in np.r_[grid.ref, grid.pv, grid.pq]
    branch_7_8 = np.flatnonzero((grid.from_bus == 6) & (grid.to_bus == 7))[0]
    assert not grid.gen_on[4] and not grid.branch_on[branch_7_8]
    reference = _runpf(_pypower_case(isolated))
    ours = solve_power_flow(grid, tol_pu=TOL_PU)
    live = np.arange(grid.n_bus) != 7
    np.testing.assert_allclose(ours.vm_pu[live], reference["bus"][live, 7], atol=1e-6)
    np.testing.assert_allclose(ours.va_deg[live], reference["bus"][live, 8], atol=1e-5)
    assert abs(ours.losses_mw - _pypower_losses_mw(reference)) < 1e-4


def test_island_without_slack_is_reported_not_crashed():
    """Cutting case14's bus 8 (and its condenser) away leaves an island with a PV bus and no
    slack angle: the Jacobian is singular, reported as non-convergence with the reason."""
    case = load_case("case14")
    branch = case.branch.copy()
    branch[13, BR_STATUS] = 0                        # 7-8, bus 8's only branch
    bus = case.bus.copy()
    bus[7, 1] = 1                                    # bus 8 a PQ bus: its angle is free
    cut = type(case)(name="case14-cut", base_mva=case.base_mva, bus=bus, gen=case.gen[:4],
                     branch=branch, source="test")
    with pytest.raises(PowerFlowNotConverged, match="singular Jacobian"):
        solve_power_flow(grid_from_case(cut))
