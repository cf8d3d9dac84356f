"""TCSC model, flow control and loss-minimising placement (Lakdja, "Transit power control using
thyristor controlled series capacitors (TCSC)"; docs/tcsc.md).

Reference values: closed forms of eq. 5, the parallel L-C impedances of eq. 3-4 computed
independently with complex numbers, pandapower's TCSC admittance and its TCSC element at a fixed
firing angle, PYPOWER's runpf with the compensated reactance, finite differences.
"""
from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest

from synth.errors import SpecError, SynthError
from synth.grid import powerflow as pf
from synth.grid.admittance import build_admittance, with_branch_reactance
from synth.grid.cases import DATA_DIR, load_grid
from synth.grid.matpower import parse_case
from synth.grid.network import grid_from_case
from synth.grid.sensitivity import loss_sensitivity
from synth.tcsc import control, device, kind, multi, placement
from test_numerics import always_infeasible

X_L, X_C = 0.3, 0.1          # the paper's values (section 5.2)
CAPACITIVE, INDUCTIVE = device.PAPER_ZONES


@pytest.fixture(scope="module")
def grid57():
    return load_grid("case57")


@pytest.fixture(scope="module")
def base57(grid57):
    return pf.solve_power_flow(grid57, tol_pu=1e-12)


@pytest.fixture(scope="module")
def context57(grid57, base57):
    return placement.PlacementContext(grid57, base57.v, pf.make_sbus(grid57), grid57.x_pu.copy(), X_L, X_C)


@pytest.fixture(scope="module")
def artifact(tmp_path_factory):
    """`synth solve lakdja-ieee57-tcsc --out p.json` in-process, once for the module."""
    from synth.cli import main

    out = tmp_path_factory.mktemp("tcsc") / "p.json"
    assert main(["solve", "lakdja-ieee57-tcsc", "--out", str(out)]) == 0
    return out


# ---------------------------------------------------------------------------- eq. 5 --------

def test_reactance_closed_form_values():
    # blocked thyristors (180 deg): the capacitor alone, -X_C
    assert device.tcsc_reactance_pu(180.0, X_L, X_C) == pytest.approx(-X_C, abs=1e-15)
    # full conduction (90 deg): X_C || X_L = X_C X_L / (X_C - X_L)
    assert device.tcsc_reactance_pu(90.0, X_L, X_C) == pytest.approx(X_C * X_L / (X_C - X_L), rel=1e-14)
    # the paper's two nominal angles, by hand: sigma(148) = 2(pi - 148 pi/180) + sin(296 deg)
    sigma = 2 * (math.pi - math.radians(148.0)) + math.sin(math.radians(296.0))
    assert device.tcsc_reactance_pu(148.0, X_L, X_C) == pytest.approx(X_C * X_L / (X_C * sigma / math.pi - X_L), rel=1e-14)
    assert device.tcsc_reactance_pu(148.0, X_L, X_C) == pytest.approx(-0.10237023, abs=1e-8)
    assert device.tcsc_reactance_pu(125.0, X_L, X_C) == pytest.approx(-0.11160705, abs=1e-8)
    values = device.tcsc_reactance_pu(np.array([90.0, 125.0, 180.0]), X_L, X_C)
    assert values.shape == (3,)


@pytest.mark.parametrize("x_l, x_c", [(0.3, 0.1), (0.1, 0.3), (0.05, 0.4)])
def test_reactance_is_the_parallel_of_capacitor_and_tcr(x_l, x_c):
    """Eq. 5 against Z_C || Z_TCR built from eq. 3 and eq. 4 with complex arithmetic."""
    alpha = np.array([92.0, 100.0, 115.0, 140.0, 150.0, 165.0, 179.0])
    resonance = device.resonance_angles_deg(x_l, x_c)
    alpha = alpha[np.all(np.abs(alpha[:, None] - resonance[None, :]) > 1.0, axis=1)] if resonance.size else alpha
    a = np.radians(alpha)
    z_tcr = 1j * x_l * np.pi / (2 * (np.pi - a) + np.sin(2 * a))
    z_c = -1j * x_c
    z = z_c * z_tcr / (z_c + z_tcr)
    np.testing.assert_allclose(device.tcsc_reactance_pu(alpha, x_l, x_c), z.imag, rtol=1e-12)
    np.testing.assert_allclose(z.real, 0.0, atol=1e-15)


def test_reactance_matches_pandapower_tcsc_admittance():
    """pandapower (test_facts) writes the TCSC admittance as y = (sigma + pi X_L / X_cvar) /
    (pi X_L) with a negative capacitor reactance X_cvar = -X_C; 1/y must be eq. 5."""
    from pandapower.pf.makeYbus_facts import calc_y_svc_pu

    alpha = np.linspace(90.0, 180.0, 19)
    np.testing.assert_allclose(1.0 / calc_y_svc_pu(np.radians(alpha), X_L, -X_C),
                               device.tcsc_reactance_pu(alpha, X_L, X_C), rtol=1e-12)


def test_paper_parameters_have_no_resonance_and_no_inductive_zone():
    """X_L / X_C = 3 > 1: the pole of eq. 5 would need sigma = 3 pi, but sigma <= pi on
    [90, 180] deg; the 'inductive' zone [90, 129] deg is capacitive, X in [-0.15, -0.1093]."""
    assert device.resonance_angles_deg(X_L, X_C).size == 0
    assert device.standard_resonance_angles_deg(X_L, X_C).size == 0
    alpha = np.linspace(90.0, 180.0, 181)
    assert np.all(device.tcsc_reactance_pu(alpha, X_L, X_C) < 0)
    assert CAPACITIVE.reactance_sign(X_L, X_C) == "capacitive"
    assert INDUCTIVE.reactance_sign(X_L, X_C) == "capacitive"
    low, high = INDUCTIVE.reactance_range_pu(X_L, X_C)
    assert low == pytest.approx(-0.15, abs=1e-14) and high == pytest.approx(-0.10930207, abs=1e-8)
    assert [z["name"] for z in device.physical_zones(X_L, X_C)] == ["capacitive"]
    assert math.isinf(INDUCTIVE.resonance_distance_deg(X_L, X_C))


def test_swapped_parameters_have_the_zones_the_paper_names():
    """With X_L = 0.1, X_C = 0.3 eq. 5 has its pole where sigma = pi/3 (123.59 deg), and the
    standard formula at 180 - 90/sqrt(3) = 128.04 deg: inductive below, capacitive above."""
    x_l, x_c = 0.1, 0.3
    (alpha_r,) = device.resonance_angles_deg(x_l, x_c)
    assert float(device.conduction_function(alpha_r)) == pytest.approx(math.pi * x_l / x_c, abs=1e-10)
    assert alpha_r == pytest.approx(123.5932, abs=1e-4)
    assert device.tcsc_reactance_pu(alpha_r - 0.5, x_l, x_c) > 0 > device.tcsc_reactance_pu(alpha_r + 0.5, x_l, x_c)
    assert abs(device.tcsc_reactance_pu(alpha_r - 1e-6, x_l, x_c)) > 1e3
    (standard_r,) = device.standard_resonance_angles_deg(x_l, x_c)
    assert standard_r == pytest.approx(180.0 - 90.0 / math.sqrt(3.0), abs=1e-12)
    assert abs(device.standard_tcsc_reactance_pu(standard_r - 1e-6, x_l, x_c)) > 1e3
    zones = device.physical_zones(x_l, x_c)
    assert [z["name"] for z in zones] == ["inductive", "capacitive"]
    # k = 3 gives two poles of the standard formula (n = 1, 2): 150 and 90 deg
    np.testing.assert_allclose(device.standard_resonance_angles_deg(0.1, 0.9), [150.0, 90.0])


def test_standard_formula_agrees_with_eq5_at_the_ends():
    for x_l, x_c in ((0.3, 0.1), (0.1, 0.3)):
        for alpha in (90.0, 180.0):
            assert device.standard_tcsc_reactance_pu(alpha, x_l, x_c) == pytest.approx(
                device.tcsc_reactance_pu(alpha, x_l, x_c), rel=1e-12)


@pytest.mark.parametrize("x_l, x_c", [(0.3, 0.1), (0.1, 0.3)])
def test_slope_matches_finite_differences(x_l, x_c):
    alpha = np.array([95.0, 110.0, 120.0, 135.0, 148.0, 160.0, 175.0])
    resonance = device.resonance_angles_deg(x_l, x_c)
    if resonance.size:
        alpha = alpha[np.abs(alpha - resonance[0]) > 3.0]
    h = 1e-5
    finite = (device.tcsc_reactance_pu(alpha + h, x_l, x_c) - device.tcsc_reactance_pu(alpha - h, x_l, x_c)) / (2 * h)
    np.testing.assert_allclose(device.tcsc_reactance_slope_pu_per_deg(alpha, x_l, x_c), finite, rtol=1e-6)
    assert np.all(device.tcsc_reactance_slope_pu_per_deg(alpha, x_l, x_c) > 0)   # monotone in each zone
    assert device.tcsc_reactance_slope_pu_per_deg(180.0, x_l, x_c) == pytest.approx(0.0, abs=1e-15)


def test_firing_angle_inverts_eq5():
    for alpha in (142.0, 148.0, 163.3, 180.0):
        x = device.tcsc_reactance_pu(alpha, X_L, X_C)
        assert device.firing_angle_deg(x, 142.0, 180.0, X_L, X_C) == pytest.approx(alpha, abs=1e-7)
    with pytest.raises(ValueError):
        device.firing_angle_deg(-0.2, 142.0, 180.0, X_L, X_C)


# ------------------------------------------------- the TCSC inside the power flow ----------

TINY_CASE = """function mpc = tiny
mpc.version = '2';
mpc.baseMVA = 100;
mpc.bus = [
1 3 0 0 0 0 1 1.0 0 110 1 1.1 0.9;
2 1 40 10 0 0 1 1.0 0 110 1 1.1 0.9;
3 1 60 20 0 0 1 1.0 0 110 1 1.1 0.9;
];
mpc.gen = [
1 0 0 999 -999 1.0 100 1 999 0;
];
mpc.branch = [
1 2 0.02 0.2 0 0 0 0 0 0 1 -360 360;
2 3 0.02 0.2 0 0 0 0 0 0 1 -360 360;
1 3 0.05 0.4 0 0 0 0 0 0 1 -360 360;
];
"""


def test_fixed_angle_tcsc_equals_pandapower_tcsc_element():
    """pandapower's own TCSC element (fixed firing angle) between an auxiliary bus and bus 3,
    after the line 1-aux, against our branch 1-3 with x + X_TCSC(alpha) (series composition:
    the line has no charging, so the two networks are the same)."""
    import pandapower as pp

    z_base = 110.0 ** 2 / 100.0
    net = pp.create_empty_network(sn_mva=100, f_hz=50)
    b = [pp.create_bus(net, 110) for _ in range(4)]
    pp.create_ext_grid(net, b[0], vm_pu=1.0)
    for f, t, r, x in ((0, 1, 0.02, 0.2), (1, 2, 0.02, 0.2), (0, 3, 0.05, 0.4)):
        pp.create_line_from_parameters(net, b[f], b[t], 1.0, r * z_base, x * z_base, 0.0, 1.0)
    pp.create_load(net, b[1], 40, 10)
    pp.create_load(net, b[2], 60, 20)
    grid = grid_from_case(parse_case(TINY_CASE, name="tiny"))
    for alpha in (100.0, 148.0, 175.0):
        net.tcsc.drop(net.tcsc.index, inplace=True)
        pp.create_tcsc(net, b[3], b[2], X_L * z_base, -X_C * z_base, set_p_to_mw=0.0,
                       thyristor_firing_angle_degree=alpha, controllable=False)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            pp.runpp(net, tolerance_mva=1e-10, numba=False)
        x = grid.x_pu.copy()
        x[2] += device.tcsc_reactance_pu(alpha, X_L, X_C)
        ours = pf.solve_power_flow(grid, x_pu=x, tol_pu=1e-12)
        np.testing.assert_allclose(ours.vm_pu, net.res_bus.vm_pu.values[:3], atol=1e-9)
        np.testing.assert_allclose(ours.va_deg, net.res_bus.va_degree.values[:3], atol=1e-7)
        assert ours.branch_pt_mw[2] == pytest.approx(net.res_tcsc.p_to_mw.values[0], abs=1e-6)
        assert net.res_tcsc.x_ohm.values[0] / z_base == pytest.approx(device.tcsc_reactance_pu(alpha, X_L, X_C), rel=1e-9)


def test_flow_control_agrees_with_pandapowers_controlled_tcsc():
    """pandapower's controllable TCSC (its own Newton-Raphson with the firing angle as a state)
    holding the TCSC's to-end flow at the value it has at 160 deg, started at 140 deg, against
    our controller holding the same branch's from-end flow: both must land on 160 deg."""
    import pandapower as pp

    z_base = 110.0 ** 2 / 100.0

    def network(setpoint_mw: float, alpha_deg: float, controllable: bool):
        net = pp.create_empty_network(sn_mva=100, f_hz=50)
        b = [pp.create_bus(net, 110) for _ in range(4)]
        pp.create_ext_grid(net, b[0], vm_pu=1.0)
        for f, t, r, x in ((0, 1, 0.02, 0.2), (1, 2, 0.02, 0.2), (0, 3, 0.05, 0.4)):
            pp.create_line_from_parameters(net, b[f], b[t], 1.0, r * z_base, x * z_base, 0.0, 1.0)
        pp.create_load(net, b[1], 40, 10)
        pp.create_load(net, b[2], 60, 20)
        pp.create_tcsc(net, b[3], b[2], X_L * z_base, -X_C * z_base, set_p_to_mw=setpoint_mw,
                       thyristor_firing_angle_degree=alpha_deg, controllable=controllable)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            pp.runpp(net, tolerance_mva=1e-11, max_iteration=60, numba=False)
        return net

    target_mw = network(0.0, 160.0, False).res_tcsc.p_to_mw.values[0]
    controlled = network(target_mw, 140.0, True)
    alpha_pandapower = controlled.res_tcsc.thyristor_firing_angle_degree.values[0]
    grid = grid_from_case(parse_case(TINY_CASE, name="tiny"))
    x = grid.x_pu.copy()
    x[2] += device.tcsc_reactance_pu(alpha_pandapower, X_L, X_C)
    at_pandapower_alpha = pf.solve_power_flow(grid, x_pu=x, tol_pu=1e-12)
    assert at_pandapower_alpha.branch_pt_mw[2] == pytest.approx(target_mw, abs=1e-6)
    ours = control.hold_branch_flow(grid, 2, at_pandapower_alpha.branch_pf_mw[2], device.TcscZone("c", 150.0, 90.0, 180.0),
                                 X_L, X_C, alpha0_deg=140.0)
    assert ours.alpha_deg == pytest.approx(alpha_pandapower, abs=1e-5)
    assert ours.alpha_deg == pytest.approx(160.0, abs=1e-5)


def test_paper_insertion_equals_pypower_with_the_same_series_reactance(context57, grid57):
    """Branch 52-53 at 148 deg (Table 2-4) against PYPOWER's runpf on MATPOWER's case57 with
    BR_X + X_TCSC(148): the independent Newton-Raphson must give the same losses and voltages."""
    from pypower.api import case57, ppoption, runpf

    k = grid57.find_branch(52, 53)
    ours = placement.insert_fixed(context57, k, "capacitive", 148.0)
    ppc = case57()
    ppc["branch"][k, 3] += device.tcsc_reactance_pu(148.0, X_L, X_C)
    result, success = runpf(ppc, ppoption(VERBOSE=0, OUT_ALL=0, PF_TOL=1e-12))
    assert success
    losses = float(np.sum(result["gen"][:, 1]) - np.sum(result["bus"][:, 2]))    # = series losses (no G_sh)
    assert ours.losses_mw == pytest.approx(losses, abs=1e-7)
    assert ours.vm_from_pu == pytest.approx(result["bus"][51, 7], abs=1e-9)
    assert ours.vm_to_pu == pytest.approx(result["bus"][52, 7], abs=1e-9)
    assert ours.p_from_mw == pytest.approx(result["branch"][k, 13], abs=1e-6)
    assert ours.max_mismatch_pu < 1e-8


def test_loss_sensitivity_matches_finite_differences():
    grid = load_grid("case14")
    base = pf.solve_power_flow(grid, tol_pu=1e-13)
    adm = build_admittance(grid)
    sensitivity = loss_sensitivity(grid, adm, base.v)
    assert sensitivity.losses_mw == pytest.approx(base.losses_mw, abs=1e-10)
    h = 1e-6
    for k in range(0, grid.n_branch, 3):
        up, down = (pf.solve_power_flow(grid, admittance=with_branch_reactance(adm, grid, k, grid.x_pu[k] + s),
                                        tol_pu=1e-13, vm0_pu=base.vm_pu, va0_rad=base.va_rad).losses_mw
                    for s in (h, -h))
        finite = (up - down) / (2 * h)
        assert sensitivity.dloss_dx_mw_per_pu[k] == pytest.approx(finite, rel=1e-5, abs=1e-5)


# ----------------------------------------------------------------- flow control ------------

@pytest.mark.parametrize(("buses", "x_from", "x_to"), [((22, 23), 0.0, -0.12), ((1, 2), 0.0, 0.25),
                                                      ((49, 50), 0.05, -0.2)])
def test_first_newton_step_through_the_base_lu_equals_the_factorised_one(context57, grid57, base57,
                                                                       buses, x_from, x_to):
    """The Jacobian of the grid with branch k's reactance changed is J + E D E^T, the 4x4 block
    of `change_powers` at f and t; solved by Woodbury through the LU of J (no factorisation),
    J' x = b agrees with a fresh LU of J' to rounding (1-2: bus 1 is the slack, bus 2 a PV bus,
    one row left; 22-23 and 49-50 PQ-PQ, four; 49-50 from a factor already off the base reactance), and a power
    flow whose first step goes that way takes the same iterations to the same solution."""
    from synth.grid.jacobian import factorise_jacobian
    k = grid57.find_branch(*buses)
    pvpq, pq = np.r_[grid57.pv, grid57.pq], grid57.pq
    x_k = context57.x_base_pu[k]
    start = with_branch_reactance(build_admittance(grid57), grid57, k, x_k + x_from)
    target = with_branch_reactance(build_admittance(grid57), grid57, k, x_k + x_to)
    v = base57.v
    updated = placement.first_step_factor(context57, k, factorise_jacobian(start.ybus, v, pvpq, pq),
                                          x_from, x_to, v)
    fresh = factorise_jacobian(target.ybus, v, pvpq, pq)
    b = np.random.default_rng(7).standard_normal(pvpq.size + pq.size)
    reference = fresh.solve(b)
    np.testing.assert_allclose(updated.solve(b), reference, rtol=0, atol=1e-12 * np.max(np.abs(reference)))
    assert updated.rows.size == (1 if buses == (1, 2) else 4)
    runs = [pf.newton_raphson(target.ybus, context57.sbus, v, grid57.ref, grid57.pv, grid57.pq, tol_pu=1e-10,
                              max_iter=20, line_search=True, first_factor=first) for first in (None, updated)]
    assert runs[0].converged and runs[1].converged and runs[0].iterations == runs[1].iterations >= 2
    np.testing.assert_allclose(runs[1].v, runs[0].v, rtol=0, atol=1e-12)


def test_a_singular_updated_jacobian_is_reported_like_a_singular_lu(grid57, base57):
    """J + E D E^T with I + D B = 0 is singular (its determinant is det J det(I + D B)): the
    Woodbury solve raises the RuntimeError a singular KLU factor raises, which Newton reports as
    not converged instead of failing. (D = -B^-1 gives I + D B = 0 only to rounding, which LAPACK
    does not call singular, so the exact zero is set.)"""
    import dataclasses

    from synth.grid.jacobian import factorise_jacobian, low_rank_updated
    pvpq, pq = np.r_[grid57.pv, grid57.pq], grid57.pq
    factor = factorise_jacobian(build_admittance(grid57).ybus, base57.v, pvpq, pq)
    rows = np.array([10, 11])
    probe = low_rank_updated(factor, rows, np.zeros((2, 2)))
    singular = dataclasses.replace(probe, d=-np.linalg.inv(probe.columns[rows]), capacitance=np.zeros((2, 2)))
    with pytest.raises(RuntimeError, match="exactly singular"):
        singular.solve(np.ones(pvpq.size + pq.size))
    adm = build_admittance(grid57)
    run = pf.newton_raphson(adm.ybus, pf.make_sbus(grid57), base57.v * 0.98, grid57.ref, grid57.pv, grid57.pq,
                            tol_pu=1e-10, max_iter=20, first_factor=singular)
    assert not run.converged and run.reason.startswith("singular Jacobian")


def test_a_brent_point_that_is_not_stationary_is_refused(context57, grid57, monkeypatch):
    """Where Brent's search on dL/dX ends at a point whose |dL/dX| exceeds the tolerance (the
    power flows along the zone jumped between solutions), the NLP reports no solution instead of
    a point that is no optimum: here brentq is made to return the middle of the bracket."""
    k = grid57.find_branch(49, 50)
    honest = placement.place_on_branch(context57, k, INDUCTIVE)
    assert honest.solved and honest.kkt_residual_mw_per_pu <= placement.KKT_TOLERANCE_MW_PER_PU
    monkeypatch.setattr(placement, "brentq", lambda f, a, b, **kw: 0.5 * (a + b))
    refused = placement.place_on_branch(context57, k, INDUCTIVE)
    assert not refused.solved and "no stationary point" in refused.reason


def test_nlp_whose_power_flows_jump_between_solutions_is_not_reported_as_an_optimum():
    """PEGASE 2869, 3224-8525, capacitive zone: solved from the base case at 15 points, L(X) falls
    over the whole zone (dL/dX between -21344 and -9709 MW/pu; 2909.635 MW at the lower end).
    Warm-started from that end's solution, the upper end's power flow lands on another solution
    (dL/dX > 0), so Brent's search is started on a bracket that joins two branches of solutions
    and ends at a point with |dL/dX| in the thousands (it was reported as the optimum, 3001.70 MW,
    before the KKT check). The NLP now says it found no stationary point."""
    grid = load_grid("case2869pegase")
    base = pf.solve_power_flow(grid, tol_pu=placement.NR_TOL_PU)
    context = placement.PlacementContext(grid, base.v, pf.make_sbus(grid), grid.x_pu.copy(), X_L, X_C)
    k = grid.find_branch(3224, 8525)
    result = placement.place_on_branch(context, k, CAPACITIVE)
    assert not result.solved and "no stationary point" in result.reason
    x_lo, _ = CAPACITIVE.reactance_range_pu(X_L, X_C)
    low = placement._BranchObjective(context, k, build_admittance(grid))(x_lo)
    assert low.losses_mw == pytest.approx(2909.635, abs=1e-3) and low.gradient_mw_per_pu < -20000


def test_flow_control_holds_a_reachable_setpoint(grid57):
    """Setpoint = the flow at alpha = 160 deg; the controller must find 160 deg again."""
    k = grid57.find_branch(22, 23)
    x = grid57.x_pu.copy()
    x[k] += device.tcsc_reactance_pu(160.0, X_L, X_C)
    target = pf.solve_power_flow(grid57, x_pu=x, tol_pu=1e-12)
    held = control.hold_branch_flow(grid57, k, target.branch_pf_mw[k], CAPACITIVE, X_L, X_C, alpha0_deg=148.0)
    assert held.alpha_deg == pytest.approx(160.0, abs=1e-5)
    assert held.p_from_mw == pytest.approx(target.branch_pf_mw[k], abs=1e-7)
    assert held.max_mismatch_pu < 1e-8
    assert np.max(np.abs(held.vm_pu - target.vm_pu)) < 1e-8
    # and the plain power flow at the angle it found carries the setpoint
    x[k] = grid57.x_pu[k] + held.x_tcsc_pu
    assert pf.solve_power_flow(grid57, x_pu=x).branch_pf_mw[k] == pytest.approx(target.branch_pf_mw[k], abs=1e-6)


def test_flow_control_reports_an_unreachable_setpoint(grid57):
    k = grid57.find_branch(22, 23)
    with pytest.raises(SynthError, match=r"unreachable in zone 'capacitive'.*reaches \[10\.70\d+, 10\.74\d+\] MW"):
        control.hold_branch_flow(grid57, k, 12.0, CAPACITIVE, X_L, X_C)


# ----------------------------------------------------------------- placement ---------------

@pytest.mark.parametrize("buses, zone", [((22, 23), CAPACITIVE), ((49, 50), INDUCTIVE), ((2, 3), INDUCTIVE),
                                         ((52, 53), CAPACITIVE), ((41, 43), INDUCTIVE)])
def test_placement_optimum_is_a_bounded_minimum(context57, grid57, buses, zone):
    k = grid57.find_branch(*buses)
    best = placement.place_on_branch(context57, k, zone)
    assert best.solved and zone.alpha_min_deg <= best.alpha_deg <= zone.alpha_max_deg
    grid_losses = [placement.insert_fixed(context57, k, zone.name, a).losses_mw
                   for a in np.linspace(zone.alpha_min_deg, zone.alpha_max_deg, 14)]
    assert best.losses_mw <= min(grid_losses) + 1e-9
    assert best.kkt_residual_mw_per_pu < 1e-6
    assert best.max_mismatch_pu < 1e-8


def test_interior_optimum_has_zero_gradient(context57, grid57):
    """49-50 in the 'inductive' zone: the minimum is inside [90, 129] deg (about 110.7 deg)."""
    best = placement.place_on_branch(context57, grid57.find_branch(49, 50), INDUCTIVE)
    assert 100.0 < best.alpha_deg < 120.0
    assert abs(best.dloss_dx_mw_per_pu) < 1e-6


def test_several_devices_do_better_than_one(context57, grid57):
    candidates = [grid57.find_branch(*b) for b in ((22, 23), (22, 38), (41, 42), (49, 50), (23, 24), (9, 10))]
    single = [placement.place_on_branch(context57, k, CAPACITIVE) for k in candidates]
    placed = multi.place_devices(context57, candidates, CAPACITIVE, 2, single)
    assert len(placed.branches) == 2
    assert placed.losses_mw < min(r.losses_mw for r in single) - 1e-3
    x = grid57.x_pu.copy()
    for k, xk in zip(placed.branches, placed.x_tcsc_pu):
        x[k] += xk
    assert pf.solve_power_flow(grid57, x_pu=x).losses_mw == pytest.approx(placed.losses_mw, abs=1e-7)


# ----------------------------------------------------- several devices: the joint SQP --------
# (the SQP and its QP step on their own: tests/test_numerics.py)

def test_joint_optimum_falls_back_to_lbfgsb_when_no_qp_is_solved(context57, grid57, monkeypatch):
    import qpsolvers

    branches = [grid57.find_branch(*b) for b in ((22, 23), (41, 42))]
    x_nominal = [device.tcsc_reactance_pu(CAPACITIVE.alpha_deg, X_L, X_C)] * 2
    reference = multi.joint_optimum(context57, branches, CAPACITIVE, x_nominal, "l-bfgs-b")
    monkeypatch.setattr(qpsolvers, "solve_problem", always_infeasible(qpsolvers.solve_problem))
    optimum = multi.joint_optimum(context57, branches, CAPACITIVE, x_nominal, "sqp-osqp")
    assert optimum.fallback and optimum.stop == "QP failed" and optimum.qp_failures > 0
    assert optimum.losses_mw == pytest.approx(reference.losses_mw, abs=1e-9)
    x_lo = CAPACITIVE.reactance_range_pu(X_L, X_C)[0]
    np.testing.assert_allclose(optimum.x_tcsc_pu, [x_lo, x_lo], atol=1e-12)   # 142 deg, as L-BFGS-B


@pytest.mark.parametrize("zone", [CAPACITIVE, INDUCTIVE], ids=["capacitive", "inductive"])
def test_sqp_joint_optimum_is_no_worse_than_lbfgsb(context57, grid57, zone):
    """Same greedy and relocations with either joint optimiser: same branches, and the SQP's
    losses not above L-BFGS-B's (the 'inductive' zone has an interior optimum on 49-50); from the
    zone's nominal angle, where the optimisers have work to do, the same local optimum within
    1e-6 MW and the SQP again not above."""
    candidates = [grid57.find_branch(*b) for b in ((22, 23), (22, 38), (41, 42), (49, 50), (35, 36), (9, 10))]
    single = [placement.place_on_branch(context57, k, zone) for k in candidates]
    sqp = multi.place_devices(context57, candidates, zone, 4, single)
    lbfgsb = multi.place_devices(context57, candidates, zone, 4, single, method="l-bfgs-b")
    assert sorted(sqp.branches) == sorted(lbfgsb.branches)
    assert sqp.losses_mw <= lbfgsb.losses_mw + 1e-9
    summary = sqp.to_dict()["joint_optimiser"]
    assert summary["method"] == "sqp-osqp" and summary["calls"] == len(sqp.joint) >= 4
    assert summary["qp_failures"] == 0 and summary["fallbacks"] == 0
    x = grid57.x_pu.copy()
    for k, xk in zip(sqp.branches, sqp.x_tcsc_pu):
        x[k] += xk
    assert pf.solve_power_flow(grid57, x_pu=x).losses_mw == pytest.approx(sqp.losses_mw, abs=1e-7)

    x_nominal = [device.tcsc_reactance_pu(zone.alpha_deg, X_L, X_C)] * 4
    from_sqp = multi.joint_optimum(context57, list(sqp.branches), zone, x_nominal, "sqp-osqp")
    from_lbfgsb = multi.joint_optimum(context57, list(sqp.branches), zone, x_nominal, "l-bfgs-b")
    assert abs(from_sqp.losses_mw - from_lbfgsb.losses_mw) < 1e-6
    assert from_sqp.losses_mw <= from_lbfgsb.losses_mw + 1e-9
    assert from_sqp.losses_mw == pytest.approx(sqp.losses_mw, abs=1e-6)


def test_jobs_spread_over_processes_give_the_same_placement(context57, grid57):
    tasks = [(grid57.find_branch(*b), CAPACITIVE) for b in ((22, 23), (22, 38), (41, 42), (49, 50))]
    one = placement.place_all(context57, tasks, jobs=1)
    two = placement.place_all(context57, tasks, jobs=2)
    assert [(r.branch, r.alpha_deg, r.losses_mw) for r in one] == [(r.branch, r.alpha_deg, r.losses_mw) for r in two]


# ----------------------------------------------------------------- spec checks -------------

def _spec(**changes):
    from problems.lakdja import spec
    raw = spec()
    raw.update(changes)
    return raw


@pytest.mark.parametrize("changes, field", [
    ({"x_l_pu": -0.3}, "x_l_pu"),
    ({"s_base_mva": 50.0}, "s_base_mva"),
    ({"zones": [{"name": "c", "alpha_deg": 125.0, "alpha_min_deg": 120.0, "alpha_max_deg": 130.0}],
      "x_l_pu": 0.1, "x_c_pu": 0.3, "insertions": [], "place_in_zones": ["c"]}, "zones[0]"),
    ({"insertions": [{"from_bus": 1, "to_bus": 57, "zone": "capacitive", "alpha_deg": 148.0}]}, "insertions[0]"),
    ({"insertions": [{"from_bus": 52, "to_bus": 53, "zone": "capacitive", "alpha_deg": 130.0}]}, "insertions[0].alpha_deg"),
    ({"place_in_zones": ["resonant"]}, "place_in_zones[0]"),
    ({"devices": 0}, "devices"),
    ({"jobs": 2}, "jobs"),                      # an execution option, not part of the problem
    ({"candidates": [[22, 99]]}, "candidates[0]"),
    ({"firing": 1}, "firing"),
    ({"q_limits": "yes"}, "q_limits"),
    ({"screening": "sometimes"}, "screening"),
    ({"zones": [{"name": "c", "alpha_deg": 126.0, "alpha_min_deg": 124.5, "alpha_max_deg": 130.0}],
      "x_l_pu": 0.1, "x_c_pu": 0.3, "insertions": [], "place_in_zones": ["c"]}, "zones[0]"),   # 0.9 deg from resonance
])
def test_bad_specs_name_the_field(changes, field):
    with pytest.raises(SpecError) as info:
        kind.parse_spec(_spec(**changes))
    assert info.value.field == field


# ----------------------------------------------------------------- end to end --------------

def test_solve_gives_optimal_with_the_reference_numbers(artifact):
    data = json.loads(artifact.read_text())
    assert data["status"] == "optimal"
    cert, controller = data["certificate"], data["controller"]
    # MATPOWER's case57 (PYPOWER runpf gives 27.8638 MW, 121.669 Mvar series losses)
    assert cert["base_losses_mw"] == pytest.approx(27.86375, abs=1e-4)
    assert cert["base_losses_mvar"] == pytest.approx(121.6694, abs=1e-3)
    assert (controller["from_bus"], controller["to_bus"], controller["alpha_deg"]) == (22, 23, 142.0)
    assert controller["x_tcsc_pu"] == pytest.approx(device.tcsc_reactance_pu(142.0, X_L, X_C), abs=1e-12)
    assert cert["losses_mw"] == pytest.approx(27.83086, abs=1e-4)
    assert cert["max_mismatch_pu"] < 1e-8 and cert["margin"] < 0
    best_inductive = cert["best_per_zone"]["inductive"]
    assert (best_inductive["from_bus"], best_inductive["to_bus"], best_inductive["alpha_deg"]) == (22, 23, 90.0)
    rankings = {z: [r for r in cert["ranking"] if r["zone"] == z] for z in ("capacitive", "inductive")}
    assert all(len(r) == 10 for r in rankings.values())
    for rows in rankings.values():
        assert [r["losses_mw"] for r in rows] == sorted(r["losses_mw"] for r in rows)
    inserted = {(i["from_bus"], i["to_bus"]): i for i in cert["paper_insertions"]}
    # the paper's insertions do NOT cut the losses on MATPOWER's case57 (docs/tcsc.md)
    assert inserted[(52, 53)]["losses_mw"] == pytest.approx(27.87961, abs=1e-4)
    assert inserted[(41, 43)]["losses_mw"] == pytest.approx(27.85652, abs=1e-4)
    assert inserted[(52, 53)]["losses_mw"] > cert["base_losses_mw"]


def test_sensitivity_ranking_against_the_exhaustive_one(artifact):
    """One adjoint solve predicts the ranking only roughly: X_TCSC is as large as many lines'
    own reactance. Linearising in the series admittance does better than in the reactance.
    The ranking covers the lines whose NLP has a power-flow solution: 62 of the 63 lines in the
    capacitive zone, 61 in the inductive one."""
    sensitivity = json.loads(artifact.read_text())["certificate"]["sensitivity"]
    for zone, solved in (("capacitive", 62), ("inductive", 61)):
        by_x, by_y = sensitivity[zone]["reactance"], sensitivity[zone]["admittance"]
        assert by_x["branches"] == solved and by_x["top"] == 10
        assert 0.0 <= by_x["top_overlap"] <= 1.0 and by_y["top_overlap"] >= by_x["top_overlap"]
        assert by_y["spearman"] > by_x["spearman"] > 0.3
        assert by_y["spearman"] > 0.6


def test_verify_passes(artifact, tmp_path):
    from synth.cli import main
    from synth.artifact import load
    from verify import verify_artifact

    report = verify_artifact(load(artifact), plots_dir=tmp_path)
    failed = [c.name for c in report.checks if not c.passed]
    assert report.passed, failed
    assert report.plots and all(p.endswith(".png") for p in report.plots)
    assert main(["verify", str(artifact), "--json"]) == 0


def test_verify_catches_a_tampered_artifact(artifact):
    from synth.artifact import Artifact
    from verify import verify_artifact

    data = json.loads(artifact.read_text())
    data["certificate"]["losses_mw"] -= 0.01
    report = verify_artifact(Artifact.from_dict(data))
    assert not report.passed
    data = json.loads(artifact.read_text())
    data["controller"]["alpha_deg"] = 160.0      # not the optimum, and X no longer matches
    report = verify_artifact(Artifact.from_dict(data))
    assert not report.passed


def test_verify_holds_bus_voltages_to_the_case_limits(artifact, monkeypatch):
    """The ramp's voltage check counts buses outside the case's own VMIN, VMAX (MATPOWER's bus
    columns 12-13), not a fixed band: with every limit wide it passes; with one bus's VMAX put
    between its |V| without and with the TCSC at nominal load, that bus counts against the TCSC
    and the check fails."""
    import dataclasses
    import verify.tcsc as verify_tcsc
    from synth.artifact import Artifact
    from verify import verify_artifact

    data = json.loads(artifact.read_text())
    grid = load_grid("case57")
    k, alpha = int(data["controller"]["branch_index"]), float(data["controller"]["alpha_deg"])
    x_with = grid.x_pu.copy()
    x_with[k] += device.tcsc_reactance_pu(alpha, X_L, X_C)
    vm_with = np.abs(pf.solve_power_flow(grid, x_pu=x_with, tol_pu=1e-10).v)
    vm_without = np.abs(pf.solve_power_flow(grid, tol_pu=1e-10).v)
    bus = int(np.argmax(vm_with - vm_without))
    assert vm_with[bus] - vm_without[bus] > 1e-4

    def check_with(vmax_at_bus):
        vmax = np.full(grid.n_bus, 1.5)
        vmax[bus] = vmax_at_bus
        wide = dataclasses.replace(grid, vmin_pu=np.full(grid.n_bus, 0.5), vmax_pu=vmax)
        monkeypatch.setattr(verify_tcsc, "load_grid", lambda case, sha256=None: wide)
        report = verify_artifact(Artifact.from_dict(data))
        return [c for c in report.checks if "voltage limits" in c.name][0]

    wide = check_with(1.5)
    assert wide.passed and wide.value == 0
    failed = check_with(0.5 * (vm_with[bus] + vm_without[bus]))
    assert not failed.passed and failed.value >= 1


def test_the_voltage_count_uses_both_limits_per_bus_and_skips_isolated_buses(grid57):
    """`_outside_limits`: below VMIN and above VMAX both count, each bus against its own limits;
    an isolated bus (type 4, out of the power flow) never counts, and the label names the band
    of the in-service buses."""
    import dataclasses
    from synth.grid.network import ISOLATED
    from verify.tcsc import _outside_limits, _voltage_limits

    vm = np.full(grid57.n_bus, 1.0)
    vm[[3, 7, 11]] = 0.93, 1.07, 0.96            # below, above, inside 0.94-1.06
    assert _outside_limits(grid57, vm) == 2
    vmin = grid57.vmin_pu.copy()
    vmin[11] = 0.97                              # bus 12's own, tighter, VMIN
    assert _outside_limits(dataclasses.replace(grid57, vmin_pu=vmin), vm) == 3
    bus_type = grid57.bus_type.copy()
    bus_type[7] = ISOLATED
    assert _outside_limits(dataclasses.replace(grid57, bus_type=bus_type), vm) == 1
    assert _voltage_limits(grid57) == ((0.94, 1.06), "0.94-1.06 pu")
    vmax = grid57.vmax_pu.copy()
    vmax[0] = 1.1
    assert _voltage_limits(dataclasses.replace(grid57, vmax_pu=vmax))[1] == \
        "0.94-1.06 pu at 56 of 57 buses, 0.94-1.1 pu at the widest"
    assert _voltage_limits(dataclasses.replace(grid57, vmax_pu=vmax, bus_type=np.where(
        np.arange(grid57.n_bus) == 0, ISOLATED, grid57.bus_type)))[1] == "0.94-1.06 pu"


def test_pegase_1354_placement_from_the_command_line_is_the_exhaustive_one_and_verifies(tmp_path):
    """`synth solve lakdja-ieee57-tcsc --set '{"case": "case1354pegase"}' --jobs 2`: screened,
    each zone's best pair is the exhaustive run's (`python -m bench.bench_tcsc --scale`:
    933-3975 at 180 deg, 1662.4179 MW; 3486-4679 at 113.3 deg, 1662.4263 MW), and `synth verify`
    passes it, the ramp's voltages held to PEGASE's own limits (0.9-1.1 pu at most buses)."""
    from synth.artifact import load
    from synth.cli import main
    from verify import verify_artifact

    out = tmp_path / "pegase.json"
    assert main(["solve", "lakdja-ieee57-tcsc", "--set", json.dumps({"case": "case1354pegase"}),
                 "--jobs", "2", "--out", str(out)]) == 0
    artifact = load(out)
    assert artifact.status == "optimal"
    best = artifact.certificate["best_per_zone"]
    assert (best["capacitive"]["from_bus"], best["capacitive"]["to_bus"]) == (933, 3975)
    assert best["capacitive"]["alpha_deg"] == 180.0
    assert best["capacitive"]["losses_mw"] == pytest.approx(1662.4179, abs=1e-4)
    assert (best["inductive"]["from_bus"], best["inductive"]["to_bus"]) == (3486, 4679)
    assert best["inductive"]["alpha_deg"] == pytest.approx(113.3, abs=0.05)
    assert best["inductive"]["losses_mw"] == pytest.approx(1662.4263, abs=1e-4)
    assert artifact.certificate["placement_method"] == "screened"
    report = verify_artifact(artifact)
    assert report.passed, [c.name for c in report.checks if not c.passed]


def test_spec_with_several_devices_and_listed_candidates():
    from problems.catalog import solve

    artifact = solve("lakdja-ieee57-tcsc", {"devices": 2, "place_in_zones": ["capacitive"], "insertions": [],
                                            "candidates": [[22, 23], [22, 38], [41, 42], [49, 50]]})
    assert artifact.status == "optimal"
    cert = artifact.certificate
    assert cert["candidates"] == 4 and len(cert["ranking"]) == 4
    several = cert["multi_device"]
    assert [(d["from_bus"], d["to_bus"]) for d in several["devices"]] == [(22, 23), (41, 42)]
    # the key figure is the joint losses of both devices, re-solved from the case's start
    assert cert["losses_mw"] == pytest.approx(several["losses_mw"], abs=1e-9)
    assert cert["losses_mw"] < cert["best_per_zone"]["capacitive"]["losses_mw"] - 0.01
    joint = several["joint_optimiser"]
    assert joint["method"] == "sqp-osqp" and joint["calls"] == len(joint["per_call"]) >= 2
    assert {"iterations", "power_flows", "rejected_steps", "qp_failures", "fallbacks"} <= set(joint)
    devices = artifact.controller["devices"]
    assert [(d["from_bus"], d["to_bus"], d["zone"]) for d in devices] == [(22, 23, "capacitive"), (41, 42, "capacitive")]
    assert {k: artifact.controller[k] for k in devices[0]} == devices[0]
    assert cert["margin"] < 0


def _several_devices_artifact():
    from problems.catalog import solve
    return solve("lakdja-ieee57-tcsc", {"devices": 3, "place_in_zones": ["capacitive"], "insertions": [],
                                        "candidates": [[22, 23], [22, 38], [41, 42], [49, 50], [23, 24]]})


def test_several_devices_are_verified_together_and_a_perturbed_one_fails(tmp_path):
    """`synth verify` re-solves the power flow with all devices (losses as certified), checks each
    device's neighbours with the others held, and the kind's check re-proves all of them: moving
    the THIRD device's angle breaks both."""
    from synth.artifact import Artifact
    from synth.pipeline import check_artifact
    from verify import verify_artifact

    artifact = _several_devices_artifact()
    assert artifact.status == "optimal" and len(artifact.controller["devices"]) == 3
    report = verify_artifact(artifact, plots_dir=tmp_path)
    assert report.passed, [c.name for c in report.checks if not c.passed]
    names = [c.name for c in report.checks]
    assert any("with all 3 devices" in n for n in names)
    assert sum("others held" in n for n in names) == 3
    assert check_artifact(artifact).proven
    data = artifact.to_dict()
    third = data["controller"]["devices"][2]
    third["alpha_deg"] = 150.0
    third["x_tcsc_pu"] = device.tcsc_reactance_pu(150.0, X_L, X_C)    # consistent with eq. 5, not optimal
    tampered = Artifact.from_dict(data)
    proof = check_artifact(tampered)
    assert not proof.proven
    assert proof.margins["|losses - certified losses| (MW)"] > 0
    assert not verify_artifact(tampered).passed
    data["controller"]["devices"][2]["branch_index"] = data["controller"]["devices"][0]["branch_index"]
    assert not check_artifact(Artifact.from_dict(data)).proven        # two devices on one branch


# ------------------------------------------------------- screening at grid scale -----------

@pytest.mark.parametrize(("case", "jobs"), [("case57", 1), ("case118", 1), ("case118", 2)])
def test_screened_placement_equals_the_exhaustive_one(case, jobs):
    """The screened placement (predictions for every line, exact NLPs in the order of their
    optimistic bounds) finds the exhaustive run's best branch, angle and losses in both of the
    paper's zones, every exact result lies above its bound, and the pairs it screened out have
    bounds above the best losses; on two worker processes too (rounds of exact NLPs)."""
    from synth.tcsc import screening

    grid = load_grid(case)
    base = pf.solve_power_flow(grid, tol_pu=placement.NR_TOL_PU)
    context = placement.PlacementContext(grid, base.v, pf.make_sbus(grid), grid.x_pu.copy(), X_L, X_C)
    lines = [int(k) for k in np.flatnonzero(grid.branch_on & ~grid.is_transformer)]
    exhaustive = placement.place_all(context, [(k, z) for z in device.PAPER_ZONES for k in lines])
    screened, reports, timings = screening.place_screened(context, lines, device.PAPER_ZONES, jobs=jobs)
    assert timings["jobs"] == jobs
    for zone, report in zip(device.PAPER_ZONES, reports):
        best = min((r for r in exhaustive if r.zone == zone.name and r.solved), key=lambda r: r.losses_mw)
        found = min((r for r in screened if r.zone == zone.name and r.solved), key=lambda r: r.losses_mw)
        assert (found.branch, found.alpha_deg, found.losses_mw) == (best.branch, best.alpha_deg, best.losses_mw)
        assert not report.fallback and report.worst_bound_ratio < 1.0
        assert report.exact + report.screened_out == len(lines) and report.exact < len(lines) / 2
        assert report.smallest_screened_bound_mw >= best.losses_mw
        # every pair solved exactly gives the same result as in the exhaustive run
        same = {(r.branch, r.zone): r for r in exhaustive}
        for r in screened:
            if r.zone == zone.name and r.solved:
                assert same[(r.branch, r.zone)].losses_mw == r.losses_mw


def test_inverse_on_workers_into_shared_memory_equals_the_serial_one():
    """J0^-1 and its transpose, filled by two forked workers into a shared mapping made before
    the fork, equal the ones this process inverts alone, bit for bit."""
    import multiprocessing

    from synth.grid.sensitivity import state_positions
    from synth.tcsc import screening

    if "fork" not in multiprocessing.get_all_start_methods():
        pytest.skip("the shared inverse needs fork")
    grid = load_grid("case118")
    base = pf.solve_power_flow(grid, tol_pu=placement.NR_TOL_PU)
    context = placement.PlacementContext(grid, base.v, pf.make_sbus(grid), grid.x_pu.copy(), X_L, X_C)
    positions = state_positions(grid)
    serial = screening.screening_base(grid, base.v, pf.make_sbus(grid), positions, grid.x_pu)
    shared = screening.screening_base(grid, base.v, pf.make_sbus(grid), positions, grid.x_pu,
                                      inverse_out=tuple(screening._shared_arrays(positions.size, 2)))
    workers = screening._Workers(shared, context, build_admittance(grid, grid.x_pu), 2)
    try:
        workers.invert()
    finally:
        workers.close()
    assert np.array_equal(shared.inverse, serial.inverse)
    assert np.array_equal(shared.inverse_t, serial.inverse.T)


def test_prediction_matches_exact_power_flows_where_it_converged():
    """The loss estimate (one Woodbury Newton step, the branch's own balance solved, chord steps,
    the adjoint-weighted residual) against the exact power flow on case57 lines, at X_lo of the
    capacitive zone: within KAPPA * baseMVA * residual + the floor wherever the exact power flow
    converges (the error model the screening relies on), and to 1e-6 MW where the residual is
    below 1e-8 pu."""
    from synth.grid.sensitivity import state_positions
    from synth.tcsc import screening

    grid = load_grid("case57")
    base = pf.solve_power_flow(grid, tol_pu=1e-12)
    sb = screening.screening_base(grid, base.v, pf.make_sbus(grid), state_positions(grid), grid.x_pu)
    lines = np.flatnonzero(grid.branch_on & ~grid.is_transformer)
    x_lo = CAPACITIVE.reactance_range_pu(X_L, X_C)[0]
    estimate = screening.predict(sb, lines, np.full((lines.size, 1), x_lo), outer_iterations=2)
    checked = tight = 0
    for i, k in enumerate(lines):
        x = grid.x_pu.copy()
        x[k] += x_lo
        exact = pf.solve_power_flow(grid, x_pu=x, tol_pu=1e-12, raise_on_failure=False,
                                    vm0_pu=base.vm_pu, va0_rad=base.va_rad)
        if not exact.converged:
            continue
        residual = estimate.residual_pu[i, 0]
        error = abs(estimate.losses_mw[i, 0] - exact.losses_mw)
        assert error <= screening.KAPPA * grid.base_mva * residual + screening.FLOOR_MW, (k, error, residual)
        checked += 1
        if residual < 1e-8:
            tight += 1
            assert error < 1e-6
    assert checked >= 55 and tight >= 30


def test_first_order_estimate_is_first_order_accurate_and_within_its_allowance():
    """Tier 0 (the adjoint estimate taken at the base point itself) against exact power flows on
    case57 lines at the capacitive zone's three points: wherever the exact power flow converges
    and the step is within FIRST_ORDER_STEP_LIMIT, the estimate exceeds the exact losses by at
    most KAPPA_FIRST_ORDER * baseMVA * step^2 + the floor (a lower bound is all the screening
    needs); and it is first-order accurate: for a small added reactance the error falls about
    fourfold when the reactance is halved."""
    from synth.grid.sensitivity import state_positions
    from synth.tcsc import screening

    grid = load_grid("case57")
    base = pf.solve_power_flow(grid, tol_pu=1e-12)
    sb = screening.screening_base(grid, base.v, pf.make_sbus(grid), state_positions(grid), grid.x_pu)
    lines = np.flatnonzero(grid.branch_on & ~grid.is_transformer)

    def exact_losses(k, x_added):
        x = grid.x_pu.copy()
        x[k] += x_added
        flow = pf.solve_power_flow(grid, x_pu=x, tol_pu=1e-12, raise_on_failure=False,
                                   vm0_pu=base.vm_pu, va0_rad=base.va_rad)
        return flow.losses_mw if flow.converged else None

    points = np.linspace(*CAPACITIVE.reactance_range_pu(X_L, X_C), 3)
    first = screening.predict_first_order(sb, lines, np.repeat(points[None, :], lines.size, axis=0))
    checked = 0
    for i, k in enumerate(lines):
        for j, x_added in enumerate(points):
            exact = exact_losses(k, x_added)
            step = first.step_pu[i, j]
            if exact is None or step > screening.FIRST_ORDER_STEP_LIMIT:
                continue
            allowance = screening.KAPPA_FIRST_ORDER * grid.base_mva * step ** 2 + screening.FLOOR_MW
            assert first.losses_mw[i, j] - exact <= allowance, (k, x_added, first.losses_mw[i, j], exact)
            checked += 1
    assert checked >= 150
    # second-order error: halving a small reactance quarters it (a first-order slip would halve it)
    small = np.array([[-1e-3, -5e-4]])
    for k in lines[:10]:
        estimate = screening.predict_first_order(sb, np.array([k]), small).losses_mw[0]
        errors = [abs(estimate[j] - exact_losses(k, small[0, j])) for j in range(2)]
        assert errors[0] > 1e-9 and 3.0 < errors[0] / errors[1] < 5.0, (k, errors)


def test_screened_spec_goes_through_the_kind_with_its_report():
    from problems.catalog import solve

    artifact = solve("lakdja-ieee57-tcsc", {"screening": "screened"})
    assert artifact.status == "optimal"
    cert = artifact.certificate
    assert cert["placement_method"] == "screened"
    assert (artifact.controller["from_bus"], artifact.controller["to_bus"], artifact.controller["alpha_deg"]) == (22, 23, 142.0)
    assert cert["losses_mw"] == pytest.approx(27.83086, abs=1e-4)
    screening = cert["screening"]
    assert [z["zone"] for z in screening["zones"]] == ["capacitive", "inductive"]
    assert all(z["smallest_screened_bound_mw"] >= z["best_losses_mw"] for z in screening["zones"])
    assert screening["exact_nlps"] + screening["screened_out"] == 126
    # the field is part of the problem: another digest than the exhaustive run's
    exhaustive = solve("lakdja-ieee57-tcsc", {"place_in_zones": ["capacitive"], "screening": "exhaustive"})
    assert exhaustive.certificate["placement_method"] == "exhaustive"


# ------------------------------------------------ generator reactive limits in the NLP -----

def test_q_limits_switch_generators_along_the_nlp():
    """With q_limits every power flow of the NLP is runpf's Q-limit loop: the NLP's losses at its
    optimum equal `solve_power_flow(..., enforce_q_limits=True)` there, differ from the losses
    without limits, and the certificate re-proves the limited solution."""
    from problems.catalog import solve

    grid = load_grid("case118")
    base = pf.solve_power_flow(grid, tol_pu=placement.NR_TOL_PU, enforce_q_limits=True)
    assert base.q_limited_gens.size == 6
    limited = placement.PlacementContext(grid, base.v, pf.make_sbus(grid), grid.x_pu.copy(), X_L, X_C, q_limits=True)
    plain = placement.PlacementContext(grid, pf.solve_power_flow(grid, tol_pu=placement.NR_TOL_PU).v,
                                       pf.make_sbus(grid), grid.x_pu.copy(), X_L, X_C)
    k = grid.find_branch(38, 65)
    with_limits = placement.place_on_branch(limited, k, CAPACITIVE)
    without = placement.place_on_branch(plain, k, CAPACITIVE)
    assert with_limits.solved and without.solved
    x = grid.x_pu.copy()
    x[k] += with_limits.x_tcsc_pu
    again = pf.solve_power_flow(grid, x_pu=x, tol_pu=1e-12, enforce_q_limits=True)
    assert with_limits.losses_mw == pytest.approx(again.losses_mw, abs=1e-7)
    assert abs(with_limits.losses_mw - without.losses_mw) > 0.01
    artifact = solve("lakdja-ieee57-tcsc", {"case": "case118", "q_limits": True, "place_in_zones": ["capacitive"],
                                            "candidates": [[38, 65], [30, 38], [8, 30], [64, 65], [26, 30]]})
    assert artifact.status == "optimal" and artifact.certificate["q_limits"]
    assert artifact.certificate["margin"] < 0
    assert len(artifact.certificate["q_limited_generators"]) >= 1


# ------------------------------------------------------ names, re-targeting, progress -----

def test_retargeted_placement_drops_the_papers_insertions_and_gets_its_own_name():
    from problems.catalog import resolve
    from synth.pipeline import normalise

    problem, raw = resolve("lakdja-ieee57-tcsc", {"case": "case14"})
    assert problem == "lakdja-tcsc-case14" and raw["insertions"] == []
    named, raw_named = resolve("lakdja-ieee57-tcsc", {"case": "case14", "name": "my-grid"})
    assert named == "my-grid"
    # the name is not part of the problem: same digest
    assert normalise(raw).digest == normalise(raw_named).digest
    kept, raw_kept = resolve("lakdja-ieee57-tcsc", {"x_l_pu": 0.3})
    assert kept == "lakdja-ieee57-tcsc" and len(raw_kept["insertions"]) == 2
    with pytest.raises(SpecError) as info:
        resolve("lakdja-ieee57-tcsc", {"name": "zerar-ts-case1"})
    assert info.value.field == "name"
    with pytest.raises(SpecError) as info:
        resolve({**raw, "name": "no/slashes"})
    assert info.value.field == "name"


def test_a_custom_spec_is_stored_under_its_name(tmp_path):
    from synth.cli import main

    from problems.catalog import resolve
    _, raw = resolve("lakdja-ieee57-tcsc", {"case": "case14", "place_in_zones": ["capacitive"]})
    spec_file = tmp_path / "spec.json"
    spec_file.write_text(json.dumps({**raw, "name": "tcsc-on-14"}))
    out = tmp_path / "a.json"
    assert main(["solve", str(spec_file), "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["problem"] == "tcsc-on-14" and "name" not in data["spec"]


def test_progress_is_throttled_with_a_known_total():
    from synth.backends import SolveOptions

    calls = []
    options = SolveOptions(progress=lambda stage, done, total: calls.append((stage, done, total)))
    progress = kind._Progress(options)
    for done in range(1, 127):
        progress("placement", done, 126)
    for done in range(1, 9):
        progress("screening", done, 8)
    placement_calls = [c for c in calls if c[0] == "placement"]
    assert 2 <= len(placement_calls) <= 11 and placement_calls[-1] == ("placement", 126, 126)
    assert all(total == 126 for _, _, total in placement_calls)
    assert [c for c in calls if c[0] == "screening"][-1] == ("screening", 8, 8)


def test_digest_covers_the_grid_content_and_remote_paths_are_refused(tmp_path):
    from synth.artifact import spec_digest
    from problems.catalog import resolve
    from synth.pipeline import normalise

    case_file = tmp_path / "grid.m"
    case_file.write_text((DATA_DIR / "case14.m").read_text())
    _, raw = resolve("lakdja-ieee57-tcsc")
    raw.update(case=str(case_file), insertions=[])
    before = spec_digest(normalise(raw).spec_dict)
    with open(case_file, "a") as handle:
        handle.write("\n% an edit that changes the file but not the name\n")
    after_spec = normalise(raw).spec_dict
    assert spec_digest(after_spec) != before
    with pytest.raises(SpecError) as info:                        # a spec posed on the old file
        normalise(dict(raw, case_sha256="0" * 64))
    assert info.value.field == "case_sha256"
    with pytest.raises(SpecError) as info:                        # over the network: no paths
        normalise(raw, allow_local_files=False)
    assert info.value.field == "case"
    _, shipped = resolve("lakdja-ieee57-tcsc")
    assert normalise(shipped, allow_local_files=False).spec_dict["case"] == "case57"


def test_spearman_rank_correlation_equals_scipy_with_and_without_ties():
    """The placement's rank correlation against scipy.stats.spearmanr (the reference), on random
    data, data with ties and a monotone pair; nan for a constant input."""
    from scipy.stats import spearmanr

    rng = np.random.default_rng(7)
    for a, b in [(rng.normal(size=50), rng.normal(size=50)),
                 (rng.integers(0, 5, size=40).astype(float), rng.integers(0, 3, size=40).astype(float)),
                 (np.arange(10.0), np.arange(10.0) ** 3)]:
        assert placement.spearman_rank_correlation(a, b) == pytest.approx(spearmanr(a, b).statistic, abs=1e-12)
    assert math.isnan(placement.spearman_rank_correlation(np.ones(5), np.arange(5.0)))


def test_a_violated_bound_sends_the_zone_back_to_exhaustive_nlps(monkeypatch):
    """The exact losses on line 22-23 (case57's best in both zones) made 1 MW lower than the
    truth, below both its bounds: when the stop rule solves it, the zone falls back to exact
    NLPs on all its pairs, reports it, and finds the exhaustive run's optimum (both runs see the
    same altered result); with one worker and with two (the workers inherit it at the fork)."""
    import dataclasses

    from synth.tcsc import screening

    grid = load_grid("case57")
    base = pf.solve_power_flow(grid, tol_pu=placement.NR_TOL_PU)
    context = placement.PlacementContext(grid, base.v, pf.make_sbus(grid), grid.x_pu.copy(), X_L, X_C)
    lines = [int(k) for k in np.flatnonzero(grid.branch_on & ~grid.is_transformer)]
    line = next(k for k in lines if (grid.bus_ids[grid.from_bus[k]], grid.bus_ids[grid.to_bus[k]]) == (22, 23))
    honest = placement.place_on_branch

    def altered(context, k, *args, **kwargs):
        result = honest(context, k, *args, **kwargs)
        return dataclasses.replace(result, losses_mw=result.losses_mw - 1.0) if k == line else result

    monkeypatch.setattr(placement, "place_on_branch", altered)
    exhaustive = placement.place_all(context, [(k, z) for z in device.PAPER_ZONES for k in lines])
    for jobs in (1, 2):
        screened, reports, _ = screening.place_screened(context, lines, device.PAPER_ZONES, jobs=jobs)
        for zone, report in zip(device.PAPER_ZONES, reports):
            assert report.fallback and report.exact == len(lines) and report.screened_out == 0
            best = min((r for r in exhaustive if r.zone == zone.name and r.solved), key=lambda r: r.losses_mw)
            found = min((r for r in screened if r.zone == zone.name and r.solved), key=lambda r: r.losses_mw)
            assert found.branch == best.branch == line and found.losses_mw == best.losses_mw
