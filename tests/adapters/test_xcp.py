"""XCP: the simulated ECU's slave to the standard, its A2L, pyxcp's own tools, link loss."""

from __future__ import annotations

import shutil
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from adapters.base import ActuatorCommand, LinkError, make_adapter
from adapters.xcp import a2l, definitions as d, protocol as P
from adapters.xcp.cellfile import load_cell_file, simulated_ecu_cell
from adapters.xcp.ecu import SimulatedEcu
from tests.adapters.conftest import REPO_ROOT, start_gateway_process, stop_process


def free_udp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_generated_a2l_parses_back_with_pya2ldb_to_the_same_objects(tmp_path):
    path = a2l.write(tmp_path / "ecu.a2l")
    objects, byte_order = a2l.read(path)
    assert byte_order == "<"
    assert set(objects) == set(d.BY_NAME)
    for name, obj in d.BY_NAME.items():
        assert objects[name] == obj, name


def test_a_non_linear_conversion_of_a_mapped_object_is_refused(tmp_path):
    text = a2l.generate().replace('LINEAR "%10.4" "deg" COEFFS_LINEAR 0.002 0',
                                  'TAB_VERB "%10.4" "deg" COMPU_TAB_REF tab')
    assert text != a2l.generate()
    (tmp_path / "bad.a2l").write_text(text, encoding="latin-1")
    from adapters.base import AdapterConfigError

    with pytest.raises(AdapterConfigError, match="Cal_throttle_deg.*not linear"):
        a2l.read(tmp_path / "bad.a2l", {"Cal_throttle_deg"})


def _ecu(engine_sim, max_cto=8, max_dto=8, **kw):
    engine_sim.reset(speed_rpm=2000.0, p_im_pa=50e3)
    sent = []
    ecu = SimulatedEcu(engine_sim, max_cto, max_dto, send=sent.append, **kw)
    return ecu, sent


def test_slave_ignores_all_but_connect_while_disconnected_and_answers_synch_with_err_cmd_synch(engine_sim):
    ecu, _ = _ecu(engine_sim)
    assert ecu.handle(bytes([P.GET_STATUS])) is None
    res = ecu.handle(bytes([P.CONNECT, 0]))
    resource, comm_mode, max_cto, max_dto, proto, transport = struct.unpack("<BBBHBB", res[1:])
    assert res[0] == P.PID_RES and resource == P.RES_CAL_PAG | P.RES_DAQ and (max_cto, max_dto) == (8, 8)
    assert ecu.handle(bytes([P.SYNCH])) == bytes([P.PID_ERR, P.ERR_CMD_SYNCH])
    assert ecu.handle(bytes([0x01])) == bytes([P.PID_ERR, P.ERR_CMD_UNKNOWN])


def test_slave_memory_access_obeys_packet_size_and_write_protection(engine_sim):
    ecu, _ = _ecu(engine_sim)
    ecu.handle(bytes([P.CONNECT, 0]))
    meas = d.BY_NAME["Meas_p_im_pa"]
    res = ecu.handle(struct.pack("<BBBBI", P.SHORT_UPLOAD, 4, 0, 0, meas.address))
    assert res[0] == P.PID_RES and struct.unpack("<f", res[1:5])[0] == pytest.approx(50e3, rel=0.05)
    assert ecu.handle(struct.pack("<BBBBI", P.SHORT_UPLOAD, 8, 0, 0, meas.address))[1] == P.ERR_OUT_OF_RANGE
    ecu.handle(struct.pack("<BBBBI", P.SET_MTA, 0, 0, 0, meas.address))
    assert ecu.handle(bytes([P.DOWNLOAD, 4, 0, 0, 0, 0])) == bytes([P.PID_ERR, P.ERR_WRITE_PROTECTED])
    assert ecu.handle(struct.pack("<BBBBI", P.SHORT_UPLOAD, 4, 0, 0, 0x5000_0000))[1] == P.ERR_ACCESS_DENIED


def test_slave_daq_configuration_sequence_errors_and_dtos(engine_sim):
    ecu, sent = _ecu(engine_sim)
    ecu.handle(bytes([P.CONNECT, 0]))
    assert ecu.handle(struct.pack("<BBH", P.ALLOC_ODT, 0, 0) + bytes([1]))[1] == P.ERR_OUT_OF_RANGE  # no list
    assert ecu.handle(struct.pack("<BBH", P.ALLOC_DAQ, 0, 1)) == bytes([P.PID_RES])
    assert ecu.handle(struct.pack("<BBH", P.ALLOC_DAQ, 0, 1))[1] == P.ERR_SEQUENCE
    assert ecu.handle(struct.pack("<BBHB", P.ALLOC_ODT, 0, 0, 1)) == bytes([P.PID_RES])
    assert ecu.handle(struct.pack("<BBHBB", P.ALLOC_ODT_ENTRY, 0, 0, 0, 2)) == bytes([P.PID_RES])
    speed, p_im = d.BY_NAME["Meas_speed_rpm"], d.BY_NAME["Meas_p_im_pa"]
    ecu.handle(struct.pack("<BBHBB", P.SET_DAQ_PTR, 0, 0, 0, 0))
    assert ecu.handle(struct.pack("<BBBBI", P.WRITE_DAQ, 0xFF, 4, 0, speed.address)) == bytes([P.PID_RES])
    # 1 PID + 4 + 4 bytes > MAX_DTO 8: the ODT would not fit a CAN frame
    assert ecu.handle(struct.pack("<BBBBI", P.WRITE_DAQ, 0xFF, 4, 0, p_im.address))[1] == P.ERR_DAQ_CONFIG
    assert ecu.handle(struct.pack("<BBBBI", P.WRITE_DAQ, 0xFF, 3, 0, p_im.address)) == bytes([P.PID_RES])
    assert ecu.handle(struct.pack("<BBHHBB", P.SET_DAQ_LIST_MODE, 0, 0, 0, 1, 0)) == bytes([P.PID_RES])
    assert ecu.handle(struct.pack("<BBH", P.START_STOP_DAQ_LIST, 2, 0)) == bytes([P.PID_RES, 0])
    assert ecu.handle(bytes([P.START_STOP_SYNCH, 1])) == bytes([P.PID_RES])
    status = ecu.handle(bytes([P.GET_STATUS]))
    assert status[1] & 0x40  # DAQ running
    block, size = d.CHARACTERISTICS[0].address, d.CHARACTERISTICS[-1].address + 2 - d.CHARACTERISTICS[0].address
    ram = bytes(ecu.ram[block - d.RAM_BASE:block - d.RAM_BASE + size])
    ecu.handle(struct.pack("<BBBBI", P.SET_MTA, 0, 0, 0, block))
    ecu.handle(bytes([P.DOWNLOAD, 6]) + ram[:6])
    assert not sent  # the counter is not written yet: no step
    ecu.handle(bytes([P.DOWNLOAD, 6]) + ram[6:])
    assert len(sent) == 1 and sent[0][0] == 0 and len(sent[0]) == 8
    assert struct.unpack("<f", sent[0][1:5])[0] == pytest.approx(engine_sim.sensors()["speed_rpm"])


def test_the_slave_takes_over_with_its_safe_demands_when_the_master_falls_silent(engine_sim):
    ecu, _ = _ecu(engine_sim, bypass_timeout_s=0.1)
    ecu.start()
    try:
        ecu.handle(bytes([P.CONNECT, 0]))
        values = {"Cal_speed_demand_rpm": 3000.0, "Cal_throttle_deg": 30.0, "Cal_wastegate": 0.2,
                  "Cal_ivo_deg": 20.0, "Cal_evc_deg": 10.0, "Cal_cmd_counter": 1.0}
        block = b"".join(d.pack(o, values[o.name]) for o in d.CHARACTERISTICS)  # in RAM order
        res = ecu.handle(struct.pack("<BBBBI", P.SHORT_DOWNLOAD, len(block), 0, 0, d.CHARACTERISTICS[0].address)
                         + block)
        assert res == bytes([P.PID_ERR, P.ERR_OUT_OF_RANGE])  # 8 + 12 bytes do not fit MAX_CTO 8
        ecu.handle(struct.pack("<BBBBI", P.SET_MTA, 0, 0, 0, d.CHARACTERISTICS[0].address))
        ecu.handle(bytes([P.DOWNLOAD, 6]) + block[:6])
        ecu.handle(bytes([P.DOWNLOAD, 6]) + block[6:])
        assert ecu.bypass_active and ecu.last_command.throttle_deg == pytest.approx(30.0, abs=0.002)
        time.sleep(0.4)
        assert not ecu.bypass_active
        cmd = ecu.last_command
        assert cmd.throttle_deg == pytest.approx(ecu.safe.idle_throttle_deg, abs=0.002)
        assert cmd.wastegate == pytest.approx(1.0, abs=1e-4)
        assert cmd.speed_demand_rpm == pytest.approx(ecu.safe.idle_speed_rpm, abs=0.25)
        assert cmd.ivo_deg == pytest.approx(20.0, abs=0.5)  # cams held
        t = engine_sim.time_s
        time.sleep(0.1)
        assert engine_sim.time_s > t  # the ECU runs the engine on its own clock now
    finally:
        ecu.stop()


@pytest.fixture
def ecu_process(tmp_path):
    port = free_udp_port()
    a2l_path = tmp_path / "ecu.a2l"
    gw = start_gateway_process(["-m", "cellctl.cli", "sim-xcp-ecu", "--listen", f"udp/127.0.0.1:{port}",
                                "--a2l-out", str(a2l_path), "--speed", "3000", "--p-im-kpa", "40"],
                               f"udp/127.0.0.1:{port}", "xcp")
    try:
        yield gw, port, a2l_path
    finally:
        stop_process(gw.proc)


def test_pyxcp_xcp_info_reads_the_simulated_ecu(ecu_process, tmp_path):
    gw, port, a2l_path = ecu_process
    conf = tmp_path / "conf.toml"
    conf.write_text(f'TRANSPORT = "ETH"\nHOST = "127.0.0.1"\nPORT = {port}\nPROTOCOL = "UDP"\n'
                    "CREATE_DAQ_TIMESTAMPS = false\n")
    exe = shutil.which("xcp-info", path=str(Path(sys.executable).parent)) or "xcp-info"
    res = subprocess.run([exe, "-c", str(conf)], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    out = res.stdout + res.stderr
    assert res.returncode == 0, out
    assert "Traceback" not in out and "Error" not in out
    for needle in ("'supportsDaq': True", "FILENAME: cellctl_sim_ecu", "'name': '10ms'", "'configType':",
                   "protocol : 1.4", "Done."):
        assert needle in out, needle


def test_killing_the_slave_fails_within_one_control_period_and_the_adapter_reconnects(ecu_process, tmp_path):
    gw, port, a2l_path = ecu_process
    cell_cfg = simulated_ecu_cell(a2l_path, f"udp/127.0.0.1:{port}", timeout_s=0.3)
    cell = make_adapter("xcp", cell_config=cell_cfg, pace="max").open()
    try:
        m0 = cell.read()
        for _ in range(10):
            cell.apply(ActuatorCommand(3000.0, m0["throttle_deg"], 1.0))
            cell.wait_next()
        assert cell.health().link_ok
        gw.proc.send_signal(signal.SIGKILL)
        gw.proc.wait(timeout=5)
        cell.apply(ActuatorCommand(3000.0, m0["throttle_deg"], 1.0))
        with pytest.raises(LinkError, match="XCP"):
            cell.wait_next()  # the first period without an answer
        h = cell.health()
        assert not h.link_ok and h.faults
        assert set(cell.read().stale) >= {"p_im_pa", "speed_rpm"}
        with pytest.raises(LinkError, match="still unreachable"):
            cell.wait_next()
        # the slave is back (a new process on the same port): the next period reconnects
        gw2 = start_gateway_process(["-m", "cellctl.cli", "sim-xcp-ecu", "--listen", f"udp/127.0.0.1:{port}"],
                                    f"udp/127.0.0.1:{port}", "xcp")
        try:
            cell.wait_next()
            assert cell.health().link_ok and not cell.read().stale
        finally:
            cell.close()
            stop_process(gw2.proc)
    finally:
        cell.close()


def test_cell_file_mistakes_are_one_line_config_errors(tmp_path):
    from adapters.base import AdapterConfigError

    bad = tmp_path / "cell.toml"
    bad.write_text('[xcp]\na2l = "ecu.a2l"\n[measurements]\nno_such_channel = "X"\n[demands]\n')
    with pytest.raises(AdapterConfigError, match="not schema channels: no_such_channel"):
        load_cell_file(bad)
    bad.write_text('[xcp]\na2l = "ecu.a2l"\n[measurements]\n[demands]\nthrottle_deg = "T"\n')
    with pytest.raises(AdapterConfigError, match="missing demands"):
        load_cell_file(bad)
    cfg = simulated_ecu_cell(tmp_path / "missing.a2l", "udp/127.0.0.1:9")
    with pytest.raises(AdapterConfigError, match="(?i)no such file"):
        make_adapter("xcp", cell_config=cfg).open()
    a2l.write(tmp_path / "ecu.a2l")
    cfg = simulated_ecu_cell(tmp_path / "ecu.a2l", "udp/127.0.0.1:9")
    cfg["demands"]["throttle_deg"] = "Cal_no_such_object"
    with pytest.raises(AdapterConfigError, match="has no MEASUREMENT/CHARACTERISTIC Cal_no_such_object"):
        make_adapter("xcp", cell_config=cfg).open()


@pytest.mark.parametrize("args, needle", [
    (["sim-xcp-ecu", "--listen", "tcp/127.0.0.1:1"], "udp/HOST:PORT"),
    (["sim-xcp-ecu", "--pace", "fast"], "--pace"),
    (["sweep", "--adapter", "xcp", "--adapter-opt", "cell=/no/such/cell.toml"], "cell file /no/such/cell.toml"),
    (["sweep", "--adapter", "xcp", "--adapter-opt", "transport=serial"], "udp or can"),
])
def test_xcp_cli_mistakes_are_one_line(args, needle):
    res = subprocess.run([sys.executable, "-m", "cellctl.cli", *args], capture_output=True, text=True, timeout=120,
                         cwd=REPO_ROOT)
    assert res.returncode == 2, res.stdout + res.stderr
    assert "Traceback" not in res.stderr and needle in res.stderr



def test_after_the_ecu_took_over_the_master_writes_every_demand_again(engine_sim):
    """The master writes only changed demands; after a pause the ECU has reverted to its
    own, so an unchanged demand must go out again (it did not: the speed stayed at idle)."""
    from adapters.sim import simulator_metadata
    from adapters.xcp.adapter import XcpAdapter

    engine_sim.reset(speed_rpm=2000.0, p_im_pa=50e3)
    served = {}
    real_serve = __import__("adapters.xcp.serve", fromlist=["serve_simulated_ecu"]).serve_simulated_ecu

    def spy(*a, **kw):
        served["ecu"] = real_serve(*a, **kw)
        return served["ecu"]

    import adapters.xcp.serve as serve_mod

    orig, serve_mod.serve_simulated_ecu = serve_mod.serve_simulated_ecu, spy
    try:
        opts, stop = XcpAdapter.serve_simulator(engine_sim, {"pace": "max", "transport": "udp"},
                                                simulator_metadata(engine_sim))
    finally:
        serve_mod.serve_simulated_ecu = orig
    try:
        with make_adapter("xcp", **opts) as cell:
            m0 = cell.read()
            cmd = ActuatorCommand(2500.0, m0["throttle_deg"] + 3.0, 0.8)
            for _ in range(5):
                cell.apply(cmd)
                cell.wait_next()
            ecu = served["ecu"].ecu
            time.sleep(0.5)  # longer than the ECU's bypass timeout
            assert not ecu.bypass_active and ecu.last_command.speed_demand_rpm == pytest.approx(ecu.safe.idle_speed_rpm)
            cell.apply(cmd)
            cell.wait_next()
            assert ecu.bypass_active
            assert ecu.last_command.speed_demand_rpm == pytest.approx(2500.0, abs=0.25)
            assert ecu.last_command.wastegate == pytest.approx(0.8, abs=1e-4)
    finally:
        stop()


def test_a_lost_odt_fails_the_period_it_belongs_to(engine_sim):
    """DAQ overrun on CAN (an ODT of the sample never arrives): that period raises."""
    from adapters.sim import simulator_metadata
    from adapters.xcp.adapter import XcpAdapter
    import adapters.xcp.serve as serve_mod

    engine_sim.reset(speed_rpm=2000.0, p_im_pa=50e3)
    served = {}
    orig = serve_mod.serve_simulated_ecu

    def spy(*a, **kw):
        served["ecu"] = orig(*a, **kw)
        return served["ecu"]

    serve_mod.serve_simulated_ecu = spy
    try:
        opts, stop = XcpAdapter.serve_simulator(engine_sim, {"pace": "max", "transport": "can"},
                                                simulator_metadata(engine_sim))
    finally:
        serve_mod.serve_simulated_ecu = orig
    try:
        opts["cell_config"]["transport"]["timeout_s"] = 0.2
        with make_adapter("xcp", **opts) as cell:
            for _ in range(3):
                cell.wait_next()
            ecu = served["ecu"].ecu
            send, dropped = ecu.send, []

            def lossy(packet):
                if packet[0] == 2 and not dropped:  # the third ODT of the next sample
                    dropped.append(packet)
                    return
                send(packet)
            ecu.send = lossy
            with pytest.raises(LinkError, match="DAQ"):
                cell.wait_next()
            assert dropped and cell.health().counters["lost_odts"] >= 1
    finally:
        stop()


def test_the_documented_cell_files_load():
    for name in ("xcp_eth.toml", "xcp_can.toml"):
        cf = load_cell_file(REPO_ROOT / "docs" / "cells" / name)
        assert set(cf.demands) == {"speed_demand_rpm", "throttle_deg", "wastegate", "ivo_deg", "evc_deg"}
        assert all(n in d.BY_NAME for n in cf.object_names())


@pytest.mark.parametrize("secret_for_master, opens", [("s3cret", True), ("wrong", False)])
def test_seed_and_key_through_pyxcp(engine_sim, tmp_path, monkeypatch, secret_for_master, opens):
    """A protected ECU refuses DAQ and downloads until unlocked; the cell file's key
    function (called by pyxcp's cond_unlock) unlocks it, a wrong key is a one-line error."""
    from adapters.xcp.seedkey import SECRET_ENV
    from adapters.xcp.serve import serve_simulated_ecu

    engine_sim.reset(speed_rpm=2000.0, p_im_pa=50e3)
    served = serve_simulated_ecu(engine_sim, "udp/127.0.0.1:0", key_secret=b"s3cret")
    try:
        path = a2l.write(tmp_path / "ecu.a2l")
        cfg = simulated_ecu_cell(path, served.endpoint)
        cfg["xcp"]["seed_n_key"] = "adapters.xcp.seedkey:sim_ecu_key"
        monkeypatch.setenv(SECRET_ENV, secret_for_master)
        cell = make_adapter("xcp", cell_config=cfg, pace="max")
        if not opens:
            with pytest.raises(LinkError, match="cannot unlock"):
                cell.open()
            return
        with cell:
            cell.wait_next()
            assert cell.health().link_ok and served.ecu.slave.protected == 0
    finally:
        served.stop()


def test_a_protected_ecu_refuses_downloads_until_unlocked(engine_sim):
    from adapters.xcp.seedkey import key_for

    ecu, _ = _ecu(engine_sim, key_secret=b"k")
    ecu.handle(bytes([P.CONNECT, 0]))
    assert ecu.handle(bytes([P.GET_STATUS]))[2] == P.RES_CAL_PAG | P.RES_DAQ
    assert ecu.handle(struct.pack("<BBH", P.ALLOC_DAQ, 0, 1)) == bytes([P.PID_ERR, P.ERR_ACCESS_LOCKED])
    res = ecu.handle(bytes([P.GET_SEED, 0, P.RES_DAQ]))
    seed = res[2:2 + res[1]]
    key = key_for(b"k", P.RES_DAQ, seed)
    assert ecu.handle(bytes([P.UNLOCK, len(key)]) + key) == bytes([P.PID_RES, P.RES_CAL_PAG])
    assert ecu.handle(struct.pack("<BBH", P.ALLOC_DAQ, 0, 1)) == bytes([P.PID_RES])
    res = ecu.handle(bytes([P.GET_SEED, 0, P.RES_CAL_PAG]))
    assert ecu.handle(bytes([P.UNLOCK, 4, 0, 0, 0, 0])) == bytes([P.PID_ERR, P.ERR_ACCESS_LOCKED])
    assert ecu.handle(bytes([P.GET_STATUS])) is None  # a wrong key ended the session


@pytest.mark.parametrize("cell", ["xcp-udp", "xcp-can"])
def test_bench_runs_the_xcp_control_loop_without_frame_errors(cell):
    from adapters.bench import bench_adapter

    row = bench_adapter(cell, periods=20)
    assert row.adapter == cell and row.periods == 20 and row.frame_errors == 0
    assert row.mean_ms > 0 and row.x_realtime == pytest.approx(10.0 / row.mean_ms)


def test_a_repeated_demand_block_is_applied_once(engine_sim):
    """The master repeats a block whose answer was lost (same counter): one engine step."""
    ecu, sent = _ecu(engine_sim, max_cto=255, max_dto=1400)
    ecu.handle(bytes([P.CONNECT, 0]))
    values = {o.name: ecu._value(o.name) for o in d.CHARACTERISTICS}
    values["Cal_cmd_counter"] = 7.0
    block = b"".join(d.pack(o, values[o.name]) for o in d.CHARACTERISTICS)
    request = struct.pack("<BBBBI", P.SHORT_DOWNLOAD, len(block), 0, 0, d.CHARACTERISTICS[0].address) + block
    for _ in range(2):
        assert ecu.handle(request) == bytes([P.PID_RES])
    assert ecu.steps == 1
    values["Cal_cmd_counter"] = 8.0
    block = b"".join(d.pack(o, values[o.name]) for o in d.CHARACTERISTICS)
    ecu.handle(struct.pack("<BBBBI", P.SHORT_DOWNLOAD, len(block), 0, 0, d.CHARACTERISTICS[0].address) + block)
    assert ecu.steps == 2
