"""Zenoh specifics: the payload encodings, bad payloads counted and dropped on both sides,
presence by liveliness, a dead gateway, a gateway on its own clock and its watchdog."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from types import SimpleNamespace

import pytest

from adapters.base import MEASURED_CHANNELS, ActuatorCommand, AdapterConfigError, AdapterError, LinkError, Quality
from adapters.base import make_adapter
from adapters.zenoh_protocol import (Keys, ProtocolError, channels_crc, decode_command, decode_meas, encode_command,
                                     encode_meas)
from tests.adapters.conftest import free_port, start_gateway_process, stop_process

CHANNELS = ("p_im_pa", "t_im_k", "speed_rpm")
CRC = channels_crc(CHANNELS)


def test_measurement_round_trip_keeps_nan_and_header_fields():
    raw = encode_meas(CHANNELS, CRC, {"p_im_pa": 51e3, "t_im_k": math.nan, "speed_rpm": 2e3}, "RUN", 42, 7, 0.07)
    assert len(raw) == 32 + 8 * len(CHANNELS)
    s = decode_meas(raw, CHANNELS, CRC)
    assert (s.state, s.seq_echo, s.step, s.time_s) == ("RUN", 42, 7, 0.07)
    assert s.values["p_im_pa"] == 51e3 and math.isnan(s.values["t_im_k"])


@pytest.mark.parametrize("mangle", [lambda b: b[:20], lambda b: b"XXXX" + b[4:], lambda b: b[:-8],
                                    lambda b: b[:8] + b"\0\0\0\0" + b[12:]])
def test_bad_measurements_are_protocol_errors(mangle):
    raw = encode_meas(CHANNELS, CRC, {}, "HOLD", 0, 0, 0.0)
    with pytest.raises(ProtocolError):
        decode_meas(mangle(raw), CHANNELS, CRC)


def test_a_different_channel_list_is_detected():
    raw = encode_meas(CHANNELS, CRC, {}, "HOLD", 0, 0, 0.0)
    other = ("p_im_pa", "speed_rpm", "t_im_k")
    with pytest.raises(ProtocolError, match="channel list"):
        decode_meas(raw, other, channels_crc(other))


@pytest.mark.parametrize("payload", [b"not json", b"[]", b'{"seq": 1, "mode": "FAST"}',
                                     b'{"seq": 1, "mode": "RUN", "throttle_deg": NaN}',
                                     b'{"mode": "RUN"}'])
def test_bad_commands_are_protocol_errors(payload):
    with pytest.raises(ProtocolError):
        decode_command(payload)


def test_command_round_trip():
    demands = dict(speed_demand_rpm=3000.0, throttle_deg=12.5, wastegate=0.4, ivo_deg=20.0, evc_deg=10.0)
    body = decode_command(encode_command(5, "RUN", demands))
    assert body["seq"] == 5 and body["mode"] == "RUN" and body["wastegate"] == 0.4


@pytest.mark.parametrize("bad", ["a/b", "*", "", "x" * 65, "a b"])
def test_cell_ids_that_would_break_key_expressions_are_refused(bad):
    with pytest.raises(ValueError):
        Keys(bad)
    with pytest.raises(AdapterConfigError):
        make_adapter("zenoh", cell_id=bad)


def _info(probe, cell_id):
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline:  # a just-opened session may not be connected yet
        for reply in probe.get(f"cell/{cell_id}/io/info", timeout=1.0):
            return json.loads(reply.ok.payload.to_bytes())
        time.sleep(0.02)
    raise AssertionError("no io/info reply")


def test_garbage_on_either_key_is_counted_and_the_cell_carries_on(zenoh_gateway, zenoh_probe):
    gw = zenoh_gateway
    keys = Keys(gw.cell_id)
    with make_adapter("zenoh", cell_id=gw.cell_id, connect=[gw.endpoint], reset={"speed_rpm": 2000.0}) as cell:
        cell.wait_next()
        bad_before = _info(zenoh_probe, gw.cell_id)["counters"]["bad_commands"]
        zenoh_probe.put(keys.cmd, b"{garbage")
        zenoh_probe.put(keys.cmd, b'{"seq": 9, "mode": "RUN", "throttle_deg": 1e400}')
        # peers do not forward for each other, so a garbage sample cannot reach the adapter from
        # the probe: hand it to the adapter's subscriber callback directly
        cell._on_meas(SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda: b"CMEA-but-not-really")))
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and _info(zenoh_probe, gw.cell_id)["counters"]["bad_commands"] < bad_before + 2:
            time.sleep(0.02)
        assert cell.counters["malformed"] == 1
        assert _info(zenoh_probe, gw.cell_id)["counters"]["bad_commands"] == bad_before + 2
        for _ in range(5):
            cell.wait_next()
        m = cell.read()
        assert all(m.quality[c] is Quality.OK for c in MEASURED_CHANNELS)
        assert cell.counters["reply_timeouts"] == 0


def test_the_gateway_announces_itself_by_liveliness(zenoh_gateway, zenoh_probe):
    keys = Keys(zenoh_gateway.cell_id)
    alive = [str(r.ok.key_expr) for r in zenoh_probe.liveliness().get(keys.alive, timeout=2.0)]
    assert alive == [keys.alive]


def test_a_refused_fault_comes_back_as_a_one_line_error(zenoh_gateway):
    gw = zenoh_gateway
    with make_adapter("zenoh", cell_id=gw.cell_id, connect=[gw.endpoint], reset={"speed_rpm": 2000.0}) as cell:
        with pytest.raises(AdapterError, match="inject refused"):
            cell.inject({"kind": "melt", "channel": "p_im_pa"})
        cell.wait_next()  # still serving


def test_no_gateway_is_a_link_error_within_the_open_timeout():
    t0 = time.monotonic()
    with pytest.raises(LinkError, match="no zenoh cell"):
        make_adapter("zenoh", cell_id="nobody", connect=[f"tcp/127.0.0.1:{free_port()}"], open_timeout_s=0.5).open()
    assert time.monotonic() - t0 < 5.0


def _fake_gateway(pace="max"):
    endpoint, cell_id = f"tcp/127.0.0.1:{free_port()}", "fake"
    return start_gateway_process(["-m", "tests.adapters.zenoh_fake_gateway", "--listen", endpoint,
                                  "--cell-id", cell_id, "--pace", pace], endpoint, cell_id)


def test_a_dead_gateway_makes_data_stale_and_the_link_faulty_without_raising():
    gw = _fake_gateway()
    try:
        cell = make_adapter("zenoh", cell_id=gw.cell_id, connect=[gw.endpoint], reply_timeout_s=0.1).open()
        try:
            cell.wait_next()
            assert cell.health().link_ok
            gw.proc.kill()
            gw.proc.wait(timeout=5)
            for _ in range(12):
                cell.wait_next()
            m = cell.read()
            assert set(MEASURED_CHANNELS) <= set(m.stale)
            h = cell.health()
            assert not h.link_ok and h.counters["reply_timeouts"] >= 10
        finally:
            cell.close()  # must not raise although the cell is gone
    finally:
        stop_process(gw.proc)


def test_a_clocked_gateway_paces_the_host_and_goes_safe_when_the_host_falls_silent(zenoh_probe):
    gw = _fake_gateway(pace="x5")
    try:
        with make_adapter("zenoh", cell_id=gw.cell_id, connect=[gw.endpoint]) as cell:
            m0 = cell.read()
            for _ in range(10):
                cell.apply(ActuatorCommand(2100.0, m0["throttle_deg"], 1.0))
                cell.wait_next()  # returns when the gateway's next period has acted on the command
            m = cell.read()
            assert m.time_s > m0.time_s and m["speed_demand_rpm"] == pytest.approx(2100.0)
            from adapters.zenoh_adapter import open_connecting_session

            probe = open_connecting_session([gw.endpoint])
            try:
                assert _info(probe, gw.cell_id)["state"] == "RUN"
                time.sleep(0.8)  # no command for longer than the 0.5 s watchdog
                info = _info(probe, gw.cell_id)
                assert info["state"] == "SAFE" and info["counters"]["watchdog_trips"] == 1
                assert info["last_command"]["wastegate"] == 1.0
            finally:
                probe.close()
    finally:
        stop_process(gw.proc)


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "cellctl.cli", *args], capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize("args, message", [(["--listen", "foo"], "--listen"), (["--cell-id", "a/b"], "cell id")])
def test_sim_gateway_user_mistakes_are_one_line_and_exit_2(args, message):
    res = run_cli("sim-gateway", *args)
    assert res.returncode == 2, res.stderr
    assert message in res.stderr and "Traceback" not in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_opening_without_a_reset_still_gets_the_first_measurement(zenoh_gateway):
    """Regression (timing dependent, seen from `cellctl sweep --adapter zenoh`): without the reset
    query in between, the first command of a fresh session could be lost and open() failed."""
    gw = zenoh_gateway
    for _ in range(3):
        with make_adapter("zenoh", cell_id=gw.cell_id, connect=[gw.endpoint], open_timeout_s=5.0) as cell:
            m = cell.read()
            assert all(m.quality[c] is Quality.OK for c in MEASURED_CHANNELS)
            assert cell.health().counters["reply_timeouts"] == 0


def test_periodic_pace_sends_one_command_per_deadline(zenoh_gateway, zenoh_probe):
    gw = zenoh_gateway
    with make_adapter("zenoh", cell_id=gw.cell_id, connect=[gw.endpoint], pace="x5", stale_timeout_s=0.5,
                      reset={"speed_rpm": 2000.0}) as cell:
        m0 = cell.read()
        t0 = time.monotonic()
        for _ in range(25):
            cell.apply(ActuatorCommand(2300.0, m0["throttle_deg"], 1.0))
            cell.wait_next()
        wall = time.monotonic() - t0
        time.sleep(0.05)  # the last command's answer
        m = cell.read()
        assert wall >= 25 * 0.01 / 5 * 0.9  # paced: 2 ms per period at x5
        assert m.time_s - m0.time_s == pytest.approx(25 * 0.01, abs=0.011)  # one step per command
        assert m["speed_demand_rpm"] == pytest.approx(2300.0)
        assert all(m.quality[c] is Quality.OK for c in MEASURED_CHANNELS)
