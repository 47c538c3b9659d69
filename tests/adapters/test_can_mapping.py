"""CAN with the cell's own DBC: the mapping file, scaling, multiplexing, counters and CRCs."""

from __future__ import annotations

import math


import pytest

from adapters.base import AdapterConfigError
from adapters.can.mapping import load_mapping
from tests.adapters.conftest import FOREIGN_MAPPING


@pytest.fixture(scope="module")
def mapping():
    return load_mapping(FOREIGN_MAPPING)


def test_a_multiplexed_big_endian_extended_message_decodes_to_schema_units(mapping):
    data = mapping.encode("AIR_MUX", 4, {"Press4_kPa": 45.3, "Temp4_degC": 30.0}, 0)
    msg = mapping.db.get_message_by_name("AIR_MUX")
    assert msg.is_extended_frame and msg.frame_id > 0x7FF
    name, mux, values, error = mapping.decode(msg.frame_id, True, data)
    assert (name, mux, error) == ("AIR_MUX", 4, None)
    p_im = next(m for m in mapping.measurements if m.channel == "p_im_pa")
    t_im = next(m for m in mapping.measurements if m.channel == "t_im_k")
    assert p_im.to_schema(values["Press4_kPa"]) == pytest.approx(45.3e3)
    assert t_im.to_schema(values["Temp4_degC"]) == pytest.approx(303.15)
    assert data[1:3] == bytes([0x11, 0xB2])  # 4530 raw, most significant byte first
    assert mapping.decode(msg.frame_id, False, data)[3] == "unknown"  # same id, standard frame: not it


def test_one_signal_may_feed_two_channels_each_with_its_own_scaling(tmp_path):
    text = FOREIGN_MAPPING.read_text().replace('dbc = "foreign_cell.dbc"',
                                               f'dbc = "{FOREIGN_MAPPING.parent}/foreign_cell.dbc"')
    old = 'n_tc_rpm = { message = "ENG_STATUS", signal = "TurboSpd" }'
    assert old in text
    (tmp_path / "s.toml").write_text(text.replace(old, 'n_tc_rpm = { message = "ENG_STATUS", signal = "EngSpd", '
                                                       'factor = 40.0 }'))
    m = load_mapping(tmp_path / "s.toml")
    msg = m.db.get_message_by_name("ENG_STATUS")
    _, _, values, _ = m.decode(msg.frame_id, True, m.encode("ENG_STATUS", None, {"EngSpd": 3000.0}, 0))
    by = {x.channel: x.to_schema(values[x.signal]) for x in m.measurements if x.message == "ENG_STATUS"}
    assert by["speed_rpm"] == pytest.approx(3000.0) and by["n_tc_rpm"] == pytest.approx(120000.0)


def test_crc_and_counter_of_the_bypass_command(mapping):
    msg = mapping.db.get_message_by_name("ECU_BYPASS_CMD")
    data = bytearray(mapping.encode("ECU_BYPASS_CMD", None, {"ThrDem_pct": 10.0, "WgDem_pct": 100.0,
                                                             "SpdDem": 3000.0}, 5))
    name, _, values, error = mapping.decode(msg.frame_id, True, bytes(data))
    assert error is None and values["AliveCtr"] == 5 and values["SpdDem"] == pytest.approx(3000.0)
    data[0] ^= 0x01
    assert mapping.decode(msg.frame_id, True, bytes(data))[3] == "checksum"


def test_a_missing_value_travels_as_not_available(mapping):
    msg = mapping.db.get_message_by_name("AIR_MUX")
    data = mapping.encode("AIR_MUX", 4, {"Press4_kPa": math.nan, "Temp4_degC": 30.0}, 0)
    _, _, values, _ = mapping.decode(msg.frame_id, True, data)
    assert math.isnan(values["Press4_kPa"]) and values["Temp4_degC"] == pytest.approx(30.0)


@pytest.mark.parametrize("edit, needle", [
    (('signal = "Press4_kPa"', 'signal = "NoSuchSignal"'), "AIR_MUX has no signal 'NoSuchSignal' in mux 4"),
    (('message = "ENG_STATUS", signal = "EngSpd"', 'message = "NOPE", signal = "EngSpd"'), "no message 'NOPE'"),
    (('p_im_pa = { message = "AIR_MUX", mux = 4,', 'p_im_pa = { message = "AIR_MUX",'), "multiplexed: give mux"),
    (('crc_algorithm = "Crc8SaeJ1850"', 'crc_algorithm = "Crc99"'), "unknown crc_algorithm"),
    (('speed_rpm = {', 'speed_rmp = {'), "'speed_rmp' is not one of"),
    (('throttle_deg = { message = "ECU_BYPASS_CMD"', '# throttle_deg = { message = "ECU_BYPASS_CMD"'),
     "[commands] misses throttle_deg"),
])
def test_mapping_mistakes_are_one_line_config_errors(tmp_path, edit, needle):
    text = FOREIGN_MAPPING.read_text().replace('dbc = "foreign_cell.dbc"',
                                               f'dbc = "{FOREIGN_MAPPING.parent}/foreign_cell.dbc"')
    assert edit[0] in text
    (tmp_path / "m.toml").write_text(text.replace(edit[0], edit[1], 1))
    with pytest.raises(AdapterConfigError) as err:
        load_mapping(tmp_path / "m.toml")
    assert needle in str(err.value)





def test_a_silent_cell_fails_the_next_period(engine_sim):
    from adapters.base import ActuatorCommand, LinkError, make_adapter
    from adapters.can.mapped import DbcCanAdapter
    from adapters.sim import simulator_metadata

    engine_sim.reset(speed_rpm=2000.0, p_im_pa=50e3)
    opts, stop = DbcCanAdapter.serve_simulator(engine_sim, {"pace": "max", "mapping": str(FOREIGN_MAPPING)},
                                               simulator_metadata(engine_sim))
    stopped = False
    try:
        with make_adapter("can-dbc", reply_timeout_s=0.2, open_timeout_s=10.0, **opts) as cell:
            m0 = cell.read()
            for _ in range(3):
                cell.apply(ActuatorCommand(2000.0, m0["throttle_deg"], 1.0))
                cell.wait_next()
            stop()
            stopped = True
            with pytest.raises(LinkError, match="silent"):
                cell.wait_next()
            assert not cell.health().link_ok
    finally:
        if not stopped:
            stop()
