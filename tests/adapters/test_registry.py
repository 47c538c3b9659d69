"""Back ends plug in as python-can's do: a registry fed by entry points, capabilities as Protocols."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import importlib

import pytest

from adapters import base
from adapters.base import (AdapterConfigError, accepts_option, adapter_class, available_adapters,
                           make_adapter, parse_adapter_options)
from adapters.capabilities import LoopbackSimulation, Resumable, SimulatedCell


@pytest.fixture
def third_party_backend(tmp_path, monkeypatch):
    """An installed distribution (a .dist-info on sys.path) whose entry point adds back end 'toy'."""
    (tmp_path / "toy_cell.py").write_text(textwrap.dedent('''
        from adapters.sim import SimAdapter

        class ToyAdapter(SimAdapter):
            kind = "toy"

            def resume(self):
                self.resumed = True
    '''))
    info = tmp_path / "toy_cell-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: toy-cell\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text("[cellctl.adapters]\ntoy = toy_cell:ToyAdapter\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    importlib.invalidate_caches()
    yield "toy"
    sys.modules.pop("toy_cell", None)


def test_an_entry_point_adds_a_back_end_everywhere_names_are_checked(third_party_backend, tmp_path):
    assert "toy" in available_adapters()
    cell = make_adapter("toy", pace="max")
    assert isinstance(cell, Resumable) and isinstance(cell, SimulatedCell)
    from cellctl.campaign import AdapterSection

    assert AdapterSection(kind="toy").kind == "toy"


def test_unknown_kind_lists_the_registered_names():
    with pytest.raises(AdapterConfigError) as err:
        adapter_class("nope")
    for name in available_adapters():
        assert name in str(err.value)
    from cellctl.campaign import AdapterSection
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="unknown adapter 'nope'"):
        AdapterSection(kind="nope")


def test_an_entry_point_to_something_that_is_not_an_adapter_is_a_config_error(monkeypatch):
    monkeypatch.setitem(base.BACKENDS, "broken", "adapters.base:Quality")
    with pytest.raises(AdapterConfigError, match="not a CellAdapter"):
        adapter_class("broken")
    monkeypatch.setitem(base.BACKENDS, "missing", "no_such_module_xyz:Cls")
    with pytest.raises(AdapterConfigError, match="cannot load"):
        adapter_class("missing")


def test_capabilities_are_protocols_not_names():
    assert issubclass(adapter_class("sim"), SimulatedCell)
    assert not issubclass(adapter_class("can"), SimulatedCell)
    assert issubclass(adapter_class("can"), LoopbackSimulation)
    assert not issubclass(adapter_class("zenoh"), SimulatedCell)
    assert not issubclass(adapter_class("sim"), Resumable)
    assert accepts_option("zenoh", "reset") and not accepts_option("sim", "reset")


@pytest.mark.parametrize("pairs, expected", [
    (["channel=can0", "bitrate=500000"], {"channel": "can0", "bitrate": 500000}),
    (["reply_timeout_s=0.5", "fd=true", 'app_name="CANape"'], {"reply_timeout_s": 0.5, "fd": True,
                                                               "app_name": "CANape"}),
    (["connect=['tcp/127.0.0.1:1', 'tcp/127.0.0.1:2']"], {"connect": ["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"]}),
])
def test_adapter_options_pass_through_as_toml_values(pairs, expected):
    assert parse_adapter_options(pairs) == expected


@pytest.mark.parametrize("bad", ["novalue", "=3", "two words=1"])
def test_a_malformed_adapter_option_is_a_config_error(bad):
    with pytest.raises(AdapterConfigError):
        parse_adapter_options([bad])


@pytest.mark.parametrize("args, needle", [
    (["sweep", "--adapter", "nope"], "unknown adapter 'nope'"),
    (["sweep", "--adapter", "sim", "--adapter-opt", "no_such_option=1"], "no_such_option"),
    (["bench", "adapters", "--adapters", "nope"], "choose from"),
])
def test_cli_adapter_mistakes_are_one_line(args, needle):
    res = subprocess.run([sys.executable, "-m", "cellctl.cli", *args], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr and needle in res.stderr


def test_a_service_thread_stops_before_start_twice_and_after_start():
    import threading

    from adapters.service_thread import ServiceThread

    svc = ServiceThread("t")
    svc.stop_thread()  # before start: nothing to join
    ran = threading.Event()

    def loop():
        ran.set()
        svc.stopping.wait(5.0)

    svc.start_thread(loop)
    svc.start_thread(loop)  # running: a second start does nothing
    assert ran.wait(2.0) and svc.running
    svc.stop_thread()
    svc.stop_thread()
    assert not svc.running
