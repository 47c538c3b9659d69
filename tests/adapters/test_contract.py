"""The adapter contract: one suite, run unchanged against every registered back end with a fixture."""

from __future__ import annotations

import math

import pytest

from adapters.base import (MEASURED_CHANNELS, ActuatorCommand, AdapterConfigError, AdapterError, CommandError,
                           Quality, make_adapter)


def run(cell, cmd, periods):
    for _ in range(periods):
        cell.apply(cmd)
        cell.wait_next()
    return cell.read()


def test_first_read_has_every_channel_with_quality_ok(simulated_cell):
    with simulated_cell.open() as cell:
        m = cell.read()
        assert set(MEASURED_CHANNELS) <= set(m.values)
        assert set(m.quality) == set(m.values)
        assert all(m.quality[c] is Quality.OK for c in MEASURED_CHANNELS), m.quality
        assert m["speed_rpm"] == pytest.approx(2000.0, rel=0.02)
        assert math.isfinite(m.time_s)
        md = cell.metadata()
        assert "displacement_m3" in md and "volumes_m3" in md


def test_wait_next_advances_cell_time_by_one_control_period(simulated_cell):
    with simulated_cell.open() as cell:
        t0 = cell.read().time_s
        for _ in range(5):
            cell.wait_next()
        assert cell.read().time_s - t0 == pytest.approx(5 * cell.control_period_s, abs=1.5e-3)


def test_applied_demands_reach_the_engine_and_show_in_the_measurement(simulated_cell):
    with simulated_cell.open() as cell:
        m0 = cell.read()
        cmd = ActuatorCommand(speed_demand_rpm=2500.0, throttle_deg=m0["throttle_deg"] + 20.0, wastegate=1.0,
                              ivo_deg=m0["ivo_deg"], evc_deg=m0["evc_deg"])
        m = run(cell, cmd, 60)
        assert m["throttle_deg"] == pytest.approx(cmd.throttle_deg, abs=0.5)
        assert m["speed_demand_rpm"] == pytest.approx(2500.0, abs=1.0)
        assert m["p_im_pa"] > m0["p_im_pa"] + 2e3
        got = simulated_cell.last_command()
        assert got.throttle_deg == pytest.approx(cmd.throttle_deg, abs=0.01)


def test_cams_left_none_are_held_where_they_are(simulated_cell):
    with simulated_cell.open() as cell:
        m0 = cell.read()
        run(cell, ActuatorCommand(2000.0, m0["throttle_deg"], 1.0), 3)
        got = simulated_cell.last_command()
        assert got.ivo_deg == pytest.approx(m0["ivo_deg"], abs=0.05)
        assert got.evc_deg == pytest.approx(m0["evc_deg"], abs=0.05)


def test_safe_state_drives_throttle_idle_wastegate_open_speed_idle(simulated_cell):
    with simulated_cell.open() as cell:
        m0 = cell.read()
        run(cell, ActuatorCommand(3000.0, m0["throttle_deg"] + 15, 0.2), 20)
        cell.safe_state()
        for _ in range(60):
            cell.wait_next()
        m = cell.read()
        safe = cell.safe
        assert m["throttle_deg"] == pytest.approx(safe.idle_throttle_deg, abs=0.5)
        assert m["wastegate"] == pytest.approx(1.0, abs=0.02)
        assert m["speed_demand_rpm"] == pytest.approx(safe.idle_speed_rpm, abs=1.0)


def test_close_drives_the_safe_state_even_after_an_exception(simulated_cell):
    with pytest.raises(RuntimeError):
        with simulated_cell.open() as cell:
            m0 = cell.read()
            run(cell, ActuatorCommand(3000.0, m0["throttle_deg"] + 15, 0.2), 3)
            raise RuntimeError("plan crashed")
    got = simulated_cell.last_command()
    assert got.wastegate == pytest.approx(1.0, abs=1e-3)
    assert got.speed_demand_rpm == pytest.approx(cell.safe.idle_speed_rpm, abs=0.5)
    assert got.throttle_deg == pytest.approx(cell.safe.idle_throttle_deg, abs=0.01)
    assert not cell.is_open
    with pytest.raises(AdapterError):
        cell.read()
    cell.close()  # idempotent


@pytest.mark.parametrize("bad", [
    dict(throttle_deg=-5.0), dict(wastegate=1.5), dict(speed_demand_rpm=math.nan), dict(ivo_deg=500.0)])
def test_out_of_range_command_is_refused_and_nothing_is_sent(simulated_cell, bad):
    with simulated_cell.open() as cell:
        m0 = cell.read()
        good = dict(speed_demand_rpm=2000.0, throttle_deg=m0["throttle_deg"], wastegate=1.0,
                    ivo_deg=m0["ivo_deg"], evc_deg=m0["evc_deg"])
        cell.apply(ActuatorCommand(**good))
        cell.wait_next()
        before = simulated_cell.last_command()
        with pytest.raises(CommandError):
            cell.apply(ActuatorCommand(**dict(good, **bad)))
        cell.wait_next()
        assert simulated_cell.last_command().wastegate == before.wastegate
        assert simulated_cell.last_command().throttle_deg == pytest.approx(before.throttle_deg)


def test_dropped_sensor_is_stale_and_others_stay_ok(simulated_cell):
    with simulated_cell.open() as cell:
        simulated_cell.inject(simulated_cell.fault(kind="dropout", channel="p_im_pa", start_s=0.0))
        for _ in range(20):
            cell.wait_next()
        m = cell.read()
        assert m.quality["p_im_pa"] is Quality.STALE
        assert math.isnan(m["p_im_pa"])
        assert m.quality["p2_pa"] is Quality.OK
        assert "p_im_pa" in cell.health().stale


def test_frozen_sensor_turns_stale_after_the_freeze_timeout(simulated_cell):
    with simulated_cell.open(freeze_timeout_s=0.2) as cell:
        simulated_cell.inject(simulated_cell.fault(kind="freeze", channel="t_im_k", start_s=0.0))
        cell.wait_next()
        assert cell.read().quality["t_im_k"] is Quality.OK
        for _ in range(40):  # a control loop reads every period
            cell.wait_next()
            m = cell.read()
        assert m.quality["t_im_k"] is Quality.STALE
        assert math.isfinite(m["t_im_k"])
        assert m.quality["p_im_pa"] is Quality.OK


def test_health_reports_a_live_link(simulated_cell):
    with simulated_cell.open() as cell:
        cell.wait_next()
        h = cell.health()
        assert h.link_ok and h.ok
        assert isinstance(dict(h.counters), dict)


def test_unknown_kind_and_unknown_option_are_config_errors():
    with pytest.raises(AdapterConfigError, match="unknown adapter"):
        make_adapter("serial-port")
    with pytest.raises(AdapterConfigError, match="sim adapter"):
        make_adapter("sim", no_such_option=1)
    with pytest.raises(AdapterConfigError, match="pace"):
        make_adapter("sim", pace="fast")


def test_the_same_commands_give_the_same_trajectory_through_every_adapter(engine_sim, zenoh_gateway, zenoh_probe):
    """Same engine, seed and command sequence: sim, CAN (quantised by the DBC) and zenoh
    (float64) must record the same trajectory, so their recordings are interchangeable."""
    from tests.adapters.conftest import _can_cell, _sim_cell, _xcp_cell, _zenoh_cell

    traces = {}
    for cell_factory in (_sim_cell(engine_sim), _can_cell(engine_sim), _zenoh_cell(zenoh_gateway, zenoh_probe),
                         _xcp_cell(engine_sim, "udp")):
        with cell_factory.open() as cell:
            m = cell.read()
            if m.time_s < 0.5 * cell.control_period_s:
                cell.wait_next()  # CAN and zenoh open with one exchange: start all at t = dt
                m = cell.read()
            th0, rows = m["throttle_deg"], []
            for k in range(150):  # 1.5 s: a throttle ramp and a wastegate step
                cell.apply(ActuatorCommand(2000.0, th0 + 0.1 * k, 1.0 if k < 100 else 0.5))
                cell.wait_next()
                m = cell.read()
                rows.append((m.time_s, m["p_im_pa"], m["p2_pa"], m["speed_rpm"], m["true_eta_v"]))
        traces[cell_factory.kind] = rows
    sim, can_, zen = (traces[k] for k in ("sim", "can", "zenoh"))
    assert sim[-1][1] > sim[0][1] + 5e3  # the manifold pressure did move
    for a, b in zip(sim, zen):
        assert a == pytest.approx(b, rel=1e-12)
    for a, b in zip(sim, can_):
        assert b[0] == pytest.approx(a[0], abs=1e-3)
        assert b[1] == pytest.approx(a[1], abs=20.0)  # p_im [Pa]: 2 Pa bits + 0.002 deg throttle bits
        assert b[2] == pytest.approx(a[2], abs=20.0)
        assert b[3] == pytest.approx(a[3], abs=0.05)
        assert b[4] == pytest.approx(a[4], abs=1e-4)
    for a, b in zip(sim, traces["xcp"]):  # float32 measurements, UWORD demands (0.002 deg throttle)
        assert b[0] == pytest.approx(a[0], abs=1e-9)
        assert b[1] == pytest.approx(a[1], abs=20.0)
        assert b[2] == pytest.approx(a[2], abs=20.0)
        assert b[3] == pytest.approx(a[3], abs=0.05)
        assert b[4] == pytest.approx(a[4], abs=1e-4)


def test_an_implausible_value_is_flagged_out_of_range_and_still_delivered(simulated_cell):
    with simulated_cell.open() as cell:
        simulated_cell.inject(simulated_cell.fault(kind="spike", channel="p_im_pa", start_s=0.0, end_s=100.0,
                                                   magnitude=400e3))
        for _ in range(3):
            cell.wait_next()
        m = cell.read()
        assert m.quality["p_im_pa"] is Quality.OUT_OF_RANGE
        assert m["p_im_pa"] > 4e5
        assert m.quality["p2_pa"] is Quality.OK


def test_an_adapter_can_be_opened_again_after_close(simulated_cell):
    import copy

    with simulated_cell.open() as cell:
        cell.wait_next()
        cell.close()
        cell.open()  # a host restarting against a cell that kept running
        m = cell.read()
        assert all(m.quality[c] is Quality.OK for c in MEASURED_CHANNELS)
        assert copy.deepcopy(m) == m  # a measurement is plain data (recorders copy and queue it)
