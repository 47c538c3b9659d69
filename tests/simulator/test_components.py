"""Component laws: values and the derivatives the linearly implicit integrator relies on."""

import math

import numpy as np
import pytest

from simulator import layout as L
from simulator.components import (
    PR_LIN, compressor_map, incompressible_flow, psi_constants, psi_flow, restriction_flow,
    throttle_angle_for, throttle_cda,
)


@pytest.fixture(scope="module")
def P(engine):
    return L.build_arrays(engine)[0]


def test_psi_is_the_textbook_flow_function_and_continuous():
    g = 1.4
    pc = psi_constants(g)
    assert pc[0] == pytest.approx(0.5283, abs=1e-4)  # critical pressure ratio
    assert pc[1] == pytest.approx(0.6847, abs=1e-4)  # choked Psi
    pr = 0.8
    exact = pr ** (1 / g) * math.sqrt(2 * g / (g - 1) * (1 - pr ** ((g - 1) / g)))
    assert psi_flow(pr, g, pc)[0] == pytest.approx(exact, rel=1e-12)
    for edge in (pc[0], PR_LIN):
        lo, hi = psi_flow(edge - 1e-9, g, pc)[0], psi_flow(edge + 1e-9, g, pc)[0]
        assert lo == pytest.approx(hi, abs=1e-6)
    assert psi_flow(1.0, g, pc)[0] == 0.0


@pytest.mark.parametrize("pa,pb", [(2e5, 1.9e5), (1e5, 4e4), (1e5, 1.0e5 - 10), (1.5e5, 1.6e5)])
def test_restriction_derivatives_match_finite_differences(pa, pb):
    g = 1.4
    pc = psi_constants(g)
    q, dqa, dqb = restriction_flow(1e-4, pa, 300.0, pb, 320.0, g, pc)
    h = 1e-3
    num_a = (restriction_flow(1e-4, pa + h, 300.0, pb, 320.0, g, pc)[0]
             - restriction_flow(1e-4, pa - h, 300.0, pb, 320.0, g, pc)[0]) / (2 * h)
    num_b = (restriction_flow(1e-4, pa, 300.0, pb + h, 320.0, g, pc)[0]
             - restriction_flow(1e-4, pa, 300.0, pb - h, 320.0, g, pc)[0]) / (2 * h)
    assert dqa == pytest.approx(num_a, rel=1e-4, abs=1e-12)
    assert dqb == pytest.approx(num_b, rel=1e-4, abs=1e-12)
    assert (q > 0) == (pa > pb)


def test_air_filter_is_incompressible_and_antisymmetric():
    q, dqb = incompressible_flow(1e-3, 1e5, 300.0, 0.99e5, 300.0, 50.0)
    assert q == pytest.approx(1e-3 * math.sqrt(2 * 1e5 * 1e3 / (L.R_AIR * 300.0)), rel=1e-12)
    assert dqb < 0
    back, _ = incompressible_flow(1e-3, 0.99e5, 300.0, 1e5, 300.0, 50.0)
    assert back == pytest.approx(-q, rel=1e-3)


def test_compressor_head_falls_with_flow_and_rises_with_speed(P):
    g = 1.4
    speeds = np.linspace(5e3, 2.5e4, 5)
    flows = np.linspace(0.0, 0.12, 7)
    pi = np.array([[compressor_map(w, q, 1e5, 298.0, P, g)[0] for q in flows] for w in speeds])
    assert np.all(np.diff(pi, axis=1) <= 0)  # no surge branch: stable in flow
    assert np.all(np.diff(pi, axis=0) > 0)
    pi0, dpi, eta, _ = compressor_map(2e4, 0.05, 1e5, 298.0, P, g)
    num = (compressor_map(2e4, 0.05 + 1e-6, 1e5, 298.0, P, g)[0]
           - compressor_map(2e4, 0.05 - 1e-6, 1e5, 298.0, P, g)[0]) / 2e-6
    assert dpi == pytest.approx(num, rel=1e-4)
    assert P[L.P_C_EMIN] <= eta <= P[L.P_C_EMAX]


def test_throttle_area_grows_with_angle_and_inverts(P):
    angles = np.linspace(0.0, 90.0, 31)
    area = np.array([throttle_cda(a, P) for a in angles])
    assert np.all(np.diff(area) > 0)
    assert area[0] == pytest.approx(P[L.P_TH_CD] * P[L.P_TH_LEAK])
    assert area[-1] == pytest.approx(P[L.P_TH_CD] * (math.pi / 4 * P[L.P_TH_D] ** 2 + P[L.P_TH_LEAK]))
    for a in (3.0, 17.0, 45.0, 80.0):
        assert throttle_angle_for(throttle_cda(a, P), P) == pytest.approx(a, abs=1e-6)
