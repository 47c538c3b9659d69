"""The PID: tracks, does not wind up against its clamp, derivative on measurement."""

import math

import pytest

from cellctl.control.pid import Pid, PidGains


def simulate(pid, setpoints, dt=0.01, tau=0.2, gain=1.0, y0=0.0, ff=0.0, disturbance=0.0):
    """First-order plant y' = (gain*u + d - y)/tau, exact discretisation."""
    a = math.exp(-dt / tau)
    y, ys, us = y0, [], []
    for r in setpoints:
        u = pid.update(r, y, dt, feedforward=ff)
        y = a * y + (1 - a) * (gain * u + disturbance)
        ys.append(y)
        us.append(u)
    return ys, us


def test_integral_action_removes_steady_error_against_disturbance():
    pid = Pid(PidGains(kp=0.5, ki=2.0), -10, 10)
    ys, _ = simulate(pid, [1.0] * 1000, disturbance=0.7)
    assert abs(ys[-1] - 1.0) < 1e-3
    # a P-only loop would keep an offset: the test can tell the difference
    p_only = Pid(PidGains(kp=0.5, ki=0.0), -10, 10)
    ys_p, _ = simulate(p_only, [1.0] * 1000, disturbance=0.7)
    assert abs(ys_p[-1] - 1.0) > 0.05


def test_output_is_clamped():
    pid = Pid(PidGains(kp=100.0, ki=50.0), 0.0, 2.0)
    _, us = simulate(pid, [10.0] * 200)
    assert max(us) <= 2.0 and min(us) >= 0.0
    assert us[-1] == 2.0


def test_back_calculation_limits_windup_and_recovers_fast():
    """Saturate for 5 s against an unreachable set point, then ask for a reachable one."""
    sp = [5.0] * 500 + [0.5] * 300
    with_aw = Pid(PidGains(kp=0.5, ki=2.0), 0.0, 1.0)
    no_aw = Pid(PidGains(kp=0.5, ki=2.0, kb=0.0), 0.0, 1.0)
    ys_aw, _ = simulate(with_aw, sp)
    ys_no, _ = simulate(no_aw, sp)
    # time (samples after the set-point change) until y is within 0.05 of 0.5
    def settle(ys):
        for k in range(500, len(ys)):
            if all(abs(y - 0.5) < 0.05 for y in ys[k:k + 20]):
                return k - 500
        return len(ys)
    assert settle(ys_aw) < 200
    assert settle(ys_no) > 2 * settle(ys_aw)
    assert abs(with_aw.integral) < 5.0 and abs(no_aw.integral) > 5.0


def test_feedforward_alone_when_gains_are_zero():
    pid = Pid(PidGains(kp=0.0, ki=0.0), -5, 5)
    assert pid.update(3.0, 0.0, 0.01, feedforward=1.25) == 1.25
    assert pid.update(3.0, 0.0, 0.01, feedforward=9.0) == 5.0


def test_derivative_acts_on_measurement_not_set_point():
    pid = Pid(PidGains(kp=0.0, ki=0.0, kd=1.0, tau_d_s=0.0), -100, 100)
    pid.update(0.0, 0.0, 0.01)
    assert pid.update(10.0, 0.0, 0.01) == 0.0  # set-point step: no kick
    u = pid.update(10.0, 0.1, 0.01)  # measurement rises 0.1 in 10 ms: d = -10
    assert u == pytest.approx(-10.0)


def test_reverse_direction_lowers_output_on_positive_error():
    pid = Pid(PidGains(kp=1.0, ki=0.0), 0.0, 1.0, direction=-1)
    assert pid.update(1.0, 0.8, 0.01, feedforward=0.5) == pytest.approx(0.3)


def test_reverse_direction_antiwindup():
    pid = Pid(PidGains(kp=0.5, ki=2.0), 0.0, 1.0, direction=-1)
    for _ in range(1000):
        pid.update(10.0, 0.0, 0.01, feedforward=0.5)  # wants < 0: clamped at 0
    assert pid.last_u == 0.0
    assert abs(pid.integral) < 10.0  # bounded by back-calculation


def test_nan_measurement_holds_integrator():
    pid = Pid(PidGains(kp=1.0, ki=1.0), -5, 5)
    for _ in range(10):
        pid.update(1.0, 0.0, 0.1)
    i = pid.integral
    u = pid.update(1.0, float("nan"), 0.1, feedforward=0.2)
    assert pid.integral == i and u == pytest.approx(0.2 + i)


def test_bad_limits_rejected():
    with pytest.raises(ValueError):
        Pid(PidGains(1, 1), 1.0, 1.0)
