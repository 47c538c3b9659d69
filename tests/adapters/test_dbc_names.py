"""The shipped DBC as a bus-log tool reads it (issue 13, item 11).

Before: throttle_deg, wastegate, speed_demand_rpm, ivo_deg and evc_deg were signal names
of both a command and a measurement frame, so CANape / asammdf bus logging decoded the
demand and the measured position into one channel; and the DBC had no BusType or
GenMsgSendType attribute.
"""

from collections import Counter

import cantools

from adapters.can import layout
from adapters.can.codec import FrameCodec

IGNORED = {"counter", "crc"}  # per-frame E2E fields, by convention the same name in every frame


def _db():
    return cantools.database.load_file(str(layout.DBC_PATH), database_format="dbc")


def test_no_signal_name_is_in_two_frames():
    names = Counter(s.name for m in _db().messages for s in m.signals if s.name not in IGNORED)
    assert [n for n, k in names.items() if k > 1] == []
    cmd = {s.name for m in _db().messages if m.name.startswith("CELLCTL_CMD") for s in m.signals}
    assert {"cmd_throttle_deg", "cmd_wastegate", "cmd_speed_demand_rpm", "cmd_ivo_deg",
            "cmd_evc_deg"} <= cmd


def test_a_bus_log_decodes_demand_and_measurement_to_two_channels():
    codec, db = FrameCodec(), _db()
    cmd = codec.encode("CELLCTL_CMD_ACT", {"throttle_deg": 30.0, "wastegate": 0.5,
                                           "speed_demand_rpm": 3000.0, "mode": 1}, 0)
    meas = codec.encode("CELL_MEAS_ACT", {"throttle_deg": 29.5, "wastegate": 0.45}, 0)
    log = {**db.decode_message(codec.frame_id("CELLCTL_CMD_ACT"), cmd),
           **db.decode_message(codec.frame_id("CELL_MEAS_ACT"), meas)}
    assert abs(log["cmd_throttle_deg"] - 30.0) < 0.01 and abs(log["throttle_deg"] - 29.5) < 0.01
    # the codec still speaks schema channels on both ends
    back = codec.decode(codec.frame_id("CELLCTL_CMD_ACT"), cmd)
    assert abs(back.values["throttle_deg"] - 30.0) < 0.01


def test_the_usual_attributes():
    db = _db()
    assert db.dbc.attributes["BusType"].value == "CAN"
    for m in db.messages:
        attrs = m.dbc.attributes
        assert m.send_type == "Cyclic", m.name
        assert attrs["GenMsgCycleTime"].value == m.cycle_time > 0, m.name
        assert "GenMsgSendType" in attrs, m.name
