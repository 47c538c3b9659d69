"""Engine definition files: both shipped engines load; every mistake is one line, exit 2."""

import subprocess
import sys
from pathlib import Path

import pytest

from simulator import EngineFileError, default_engine_path, load_engine
from simulator.engine_file import ENGINES_DIR, EngineDefinition

GOOD = default_engine_path().read_text()


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "cellctl.cli", *args], capture_output=True,
                          text=True, timeout=300)


def test_every_shipped_engine_loads_and_differs():
    engines = [load_engine(p) for p in sorted(ENGINES_DIR.glob("*.toml"))]
    assert len(engines) >= 2
    assert len({e.name for e in engines}) == len(engines)
    assert len({(e.geometry.cylinders, e.displacement_m3, e.volumes_m3) for e in engines}) == len(engines)
    assert len({e.sha256 for e in engines}) == len(engines)


def test_every_field_documents_its_unit():
    """Numbers carry their unit in brackets; flags and choices at least say what they are."""
    section = EngineDefinition.__mro__[1]

    def walk(model):
        for name, field in model.model_fields.items():
            ann = field.annotation
            if isinstance(ann, type) and issubclass(ann, section):
                walk(ann)
                continue
            desc = field.description or ""
            assert len(desc) > 10, f"{model.__name__}.{name}: no description"
            if ann in (float, int, list[float]):
                assert "[" in desc and "]" in desc, f"{model.__name__}.{name}: no unit in {desc!r}"
    walk(EngineDefinition)


def edited(tmp_path: Path, old: str, new: str) -> Path:
    assert old in GOOD
    p = tmp_path / "bad.toml"
    p.write_text(GOOD.replace(old, new, 1))
    return p


CASES = [
    ("[volumes]\n", "[volumes]\nvolume_litres = 2\n", "volumes.volume_litres: unknown key"),
    ("boost_m3 = 0.0060\n", "", "volumes.boost_m3: missing field"),
    ("boost_m3 = 0.0060", "boost_m3 = -0.006", "volumes.boost_m3: must be > 0"),
    ("cylinders = 3", "cylinders = 40", "geometry.cylinders: must be <= 16"),
    ("cylinders = 3", "cylinders = \"three\"", "geometry.cylinders:"),
    ("ivo_default_deg = 10.0", "ivo_default_deg = 70.0", "cams: ivo_default_deg must lie in"),
    ("[numerics]", "[numerics", "TOML syntax error"),
    ("speed_max_rpm = 6500.0", "speed_max_rpm = 700.0", "limits: idle_rpm must be < speed_max_rpm"),
]


@pytest.mark.parametrize("old,new,message", CASES)
def test_bad_file_is_one_line_naming_the_field(tmp_path, old, new, message):
    path = edited(tmp_path, old, new)
    with pytest.raises(EngineFileError) as exc:
        load_engine(path)
    text = str(exc.value)
    assert "\n" not in text
    assert text.startswith("bad.toml: ")
    assert message in text


def test_missing_file_is_a_one_line_error(tmp_path):
    with pytest.raises(EngineFileError, match="no such engine file"):
        load_engine(tmp_path / "nope.toml")


@pytest.mark.parametrize("old,new,message", [CASES[0], CASES[2], CASES[6]])
def test_cli_reports_a_bad_engine_file_with_exit_2(tmp_path, old, new, message):
    res = run_cli("sim", "steady", "--engine", str(edited(tmp_path, old, new)), "--p-im", "0.5")
    assert res.returncode == 2
    assert "Traceback" not in res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cellctl: error: bad.toml: ")
    assert message in lines[0]


def test_cli_reports_a_missing_engine_file_with_exit_2(tmp_path):
    res = run_cli("sim", "steady", "--engine", str(tmp_path / "nope.toml"), "--p-im", "0.5")
    assert res.returncode == 2
    assert res.stderr.count("\n") == 1 and "no such engine file" in res.stderr
