"""CAN specifics: the DBC matches its schema, the codec's checks, bad frames counted and
dropped without stopping the cell, stale data, the gateway's side and periodic sending."""

from __future__ import annotations

import math
import time
import uuid

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from adapters.base import MEASURED_CHANNELS, ActuatorCommand, LinkError, Quality, make_adapter
from adapters.can import CanGateway, layout
from adapters.can.codec import DecodedFrame, FrameCodec, FrameError, crc8_j1850
from tests.adapters.fake_sim import FakeSimulator

CODEC = FrameCodec()


def test_shipped_dbc_is_generated_from_the_layout_schema():
    """Fails on drift: regenerate with `python -m adapters.can.layout --write`."""
    assert layout.DBC_PATH.read_text() == layout.dbc_text()


def test_every_measured_and_truth_channel_has_a_signal_within_the_payload_bits():
    layout.check_layout()
    names = {s.name for f in layout.MEASUREMENT_FRAMES for s in f.signals}
    assert set(MEASURED_CHANNELS) <= names


def test_crc8_j1850_check_value():
    # the standard check value of CRC-8/SAE-J1850 over ASCII "123456789" is 0x4B; our variant
    # prefixes the frame id, so check the bare polynomial through a zero-free construction
    crc = 0xFF
    from adapters.can.codec import _CRC_TABLE
    for b in b"123456789":
        crc = _CRC_TABLE[crc ^ b]
    assert crc ^ 0xFF == 0x4B
    assert crc8_j1850(0x204, bytes(7)) != crc8_j1850(0x205, bytes(7))  # the id is protected too


@settings(max_examples=60, deadline=None)
@given(p=st.floats(1e4, 4e5), t=st.floats(200, 450), t2=st.floats(200, 550), counter=st.integers(0, 15))
def test_encode_decode_round_trip_within_half_a_bit(p, t, t2, counter):
    data = CODEC.encode("CELL_MEAS_MANIFOLD", {"p_im_pa": p, "t_im_k": t, "t_c_out_k": t2}, counter)
    out = CODEC.decode(CODEC.frame_id("CELL_MEAS_MANIFOLD"), data)
    assert isinstance(out, DecodedFrame) and out.counter == counter
    assert out.values["p_im_pa"] == pytest.approx(p, abs=1.0 + 1e-9)
    assert out.values["t_im_k"] == pytest.approx(t, abs=0.0125 + 1e-9)


def test_not_available_travels_as_nan():
    data = CODEC.encode("CELL_MEAS_CAM", {"ivo_deg": math.nan, "evc_deg": 12.5}, 0)
    out = CODEC.decode(CODEC.frame_id("CELL_MEAS_CAM"), data)
    assert math.isnan(out.values["ivo_deg"]) and out.values["evc_deg"] == pytest.approx(12.5)


def _valid(name="CELL_MEAS_ACT", **values):
    values = {"throttle_deg": 10.0, "wastegate": 0.5, **values}
    return CODEC.frame_id(name), bytearray(CODEC.encode(name, values, 3))


def test_decode_names_what_is_wrong_with_a_bad_frame():
    fid, data = _valid()
    bad_crc = bytearray(data)
    bad_crc[0] ^= 0x01
    assert CODEC.decode(fid, bytes(bad_crc)).kind == "checksum"
    assert CODEC.decode(fid, bytes(data[:5])).kind == "malformed"
    assert CODEC.decode(0x555, bytes(data)).kind == "unknown"
    assert CODEC.decode(fid, bytes(data), is_extended_id=True).kind == "unknown"
    # wastegate raw 65000 -> 1.3: encodable, but outside the DBC range [0, 1.25]
    raw = bytearray(data)
    raw[2], raw[3] = 65000 & 0xFF, 65000 >> 8
    raw[7] = crc8_j1850(fid, bytes(raw[:7]))
    err = CODEC.decode(fid, bytes(raw))
    assert isinstance(err, FrameError) and err.kind == "out_of_range" and "wastegate" in err.detail


@pytest.fixture
def can_cell():
    """(gateway, adapter, injector bus) on a private virtual channel, lock-stepped."""
    channel = f"cellctl-can-{uuid.uuid4().hex}"
    sim = FakeSimulator(seed=3)
    gw = CanGateway(sim, interface="virtual", channel=channel, actuators_factory=lambda c: c).start()
    injector = can.Bus(interface="virtual", channel=channel)
    cell = make_adapter("can", interface="virtual", channel=channel, pace="max", metadata=gw.metadata(),
                        reply_timeout_s=0.2, stale_timeout_s=0.05)
    try:
        with cell:
            yield gw, cell, injector
    finally:
        injector.shutdown()
        gw.stop()


def _step(cell, n):
    m0 = cell.read()
    for _ in range(n):
        cell.apply(ActuatorCommand(2000.0, m0["throttle_deg"], 1.0))
        cell.wait_next()
    return cell.read()


def test_garbage_frames_are_counted_dropped_and_the_cell_carries_on(can_cell):
    gw, cell, injector = can_cell
    _step(cell, 3)
    before = cell.counters
    fid, data = _valid()
    bad_crc = bytearray(data)
    bad_crc[1] ^= 0xFF
    injector.send(can.Message(arbitration_id=0x7AB, data=b"\xde\xad\xbe\xef", is_extended_id=False))
    injector.send(can.Message(arbitration_id=fid, data=bytes(data[:6]), is_extended_id=False))
    injector.send(can.Message(arbitration_id=fid, data=bytes(bad_crc), is_extended_id=False))
    m = _step(cell, 5)
    after = cell.counters
    assert after["unknown"] - before["unknown"] == 1
    assert after["malformed"] - before["malformed"] == 1
    assert after["checksum"] - before["checksum"] == 1
    assert after["reply_timeouts"] == 0
    assert all(m.quality[c] is Quality.OK for c in MEASURED_CHANNELS)
    assert m["wastegate"] != pytest.approx(0.5, abs=1e-3)  # the forged frame's value never got in
    assert gw.counters["unknown"] + gw.counters["malformed"] + gw.counters["checksum"] >= 1  # gateway saw them too


def test_a_repeated_measurement_counter_is_dropped_and_a_jump_counts_lost_frames(can_cell):
    gw, cell, injector = can_cell
    _step(cell, 2)
    name = "CELL_MEAS_EXHAUST"
    last = gw._tx_counter[name]
    before = cell.counters
    values = {"p_em_pa": 150e3, "t_em_k": 950.0}
    injector.send(can.Message(arbitration_id=CODEC.frame_id(name), data=CODEC.encode(name, values, last),
                              is_extended_id=False))
    time.sleep(0.05)
    assert cell.counters["counter_repeat"] - before["counter_repeat"] == 1
    injector.send(can.Message(arbitration_id=CODEC.frame_id(name), data=CODEC.encode(name, values, last + 4),
                              is_extended_id=False))
    time.sleep(0.05)
    assert cell.counters["lost_frames"] - before["lost_frames"] == 3


def test_a_missing_frame_makes_its_channels_stale_and_the_rest_stays_ok(can_cell):
    gw, cell, _ = can_cell
    _step(cell, 2)
    gw._frames = tuple(f for f in gw._frames if f.name != "CELL_MEAS_MANIFOLD")
    m = _step(cell, 2)  # within the stale timeout (5 periods): still fresh
    assert m.quality["p_im_pa"] is Quality.OK
    m = _step(cell, 6)
    assert {"p_im_pa", "t_im_k", "t_c_out_k"} <= set(m.stale)
    assert m.quality["p2_pa"] is Quality.OK
    h = cell.health()
    assert h.link_ok and not h.ok and any("p_im_pa" in f for f in h.faults)


def test_a_silent_cell_is_a_link_fault_not_an_exception(can_cell):
    gw, cell, _ = can_cell
    _step(cell, 2)
    gw.stop()
    m = _step(cell, 7)  # each wait_next waits reply_timeout_s = 0.2 s at most
    assert set(MEASURED_CHANNELS) <= set(m.stale)
    h = cell.health()
    assert not h.link_ok and h.counters["reply_timeouts"] >= 7
    assert math.isfinite(m.time_s)


def test_gateway_ignores_bad_command_frames_and_does_not_step():
    sim = FakeSimulator()
    gw = CanGateway(sim, interface="virtual", channel=f"gw-{uuid.uuid4().hex}", actuators_factory=lambda c: c)
    gw.start()
    try:
        act = {"throttle_deg": 30.0, "wastegate": 0.2, "speed_demand_rpm": 2500.0, "mode": 1}
        data = bytearray(CODEC.encode("CELLCTL_CMD_ACT", act, 1))
        data[7] ^= 0x5A
        gw.handle(can.Message(arbitration_id=0x100, data=bytes(data), is_extended_id=False))
        assert gw.counters["checksum"] == 1 and gw.counters["steps"] == 0 and sim.commands == []
        gw.handle(can.Message(arbitration_id=0x100, data=CODEC.encode("CELLCTL_CMD_ACT", act, 2),
                              is_extended_id=False))
        assert gw.counters["steps"] == 1 and sim.commands[-1].throttle_deg == pytest.approx(30.0, abs=0.002)
        gw.handle(can.Message(arbitration_id=0x100, data=CODEC.encode("CELLCTL_CMD_ACT", act, 2),
                              is_extended_id=False))  # same counter again: a stuck sender
        assert gw.counters["counter_repeat"] == 1 and gw.counters["steps"] == 1
    finally:
        gw.stop()


def test_periodic_pace_keeps_sending_commands_between_control_calls():
    channel = f"cellctl-can-{uuid.uuid4().hex}"
    sim = FakeSimulator()
    with CanGateway(sim, interface="virtual", channel=channel, actuators_factory=lambda c: c) as gw:
        with make_adapter("can", interface="virtual", channel=channel, pace="x5", metadata=gw.metadata(),
                          stale_timeout_s=0.5) as cell:
            m0 = cell.read()
            cell.apply(ActuatorCommand(2200.0, m0["throttle_deg"] + 5.0, 1.0))
            steps = gw.counters["steps"]
            time.sleep(0.2)  # no wait_next: the ECU still gets its 500 Hz (x5) command stream
            assert gw.counters["steps"] - steps >= 20
            for _ in range(20):
                cell.wait_next()
            m = cell.read()
            assert m["speed_demand_rpm"] == pytest.approx(2200.0, abs=0.5)
            assert not [(c, m.quality[c], m[c]) for c in MEASURED_CHANNELS if m.quality[c] is not Quality.OK]
        assert gw.state == "SAFE"  # close() sent the safe state before stopping


def test_no_cell_on_the_bus_is_a_one_line_link_error():
    with pytest.raises(LinkError, match="no CELL_STATUS"):
        make_adapter("can", interface="virtual", channel=f"empty-{uuid.uuid4().hex}", pace="max",
                     open_timeout_s=0.2).open()
    with pytest.raises(LinkError, match="cannot open CAN bus"):
        make_adapter("can", interface="no_such_interface", channel="x").open()


def test_a_bus_that_refuses_to_send_is_a_health_fault_not_an_exception(can_cell, monkeypatch):
    gw, cell, _ = can_cell
    _step(cell, 2)

    def refuse(msg, timeout=None):
        raise can.CanOperationError("bus off")

    monkeypatch.setattr(cell._bus, "send", refuse)
    _step(cell, 7)
    h = cell.health()
    assert h.counters["tx_errors"] >= 7
    assert any("bus off" in f for f in h.faults) and not h.link_ok
    monkeypatch.undo()
    for _ in range(2):
        cell.wait_next()
    assert cell.health().ok
