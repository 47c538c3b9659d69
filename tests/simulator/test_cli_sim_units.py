"""`cellctl sim steady --p-im` takes kPa like every other command; bar is named (issue 13, item 6)."""

import subprocess
import sys


def _run(*args):
    return subprocess.run([sys.executable, "-m", "cellctl.cli", "sim", "steady", *args],
                          capture_output=True, text=True, timeout=120)


def test_bar_given_without_a_unit_is_refused_and_says_kpa():
    res = _run("--p-im", "0.4:1.6:0.1")
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cellctl: error: --p-im:"), res.stderr
    assert "without a unit is kPa" in lines[0] and "1.5bar" in lines[0]


def test_kpa_and_explicit_units_give_the_same_points():
    import json

    a = json.loads(_run("--p-im", "40:80:20", "--json").stdout)
    b = json.loads(_run("--p-im", "0.4:0.8:0.2bar", "--json").stdout)
    c = json.loads(_run("--p-im", "40000Pa,60kPa,0.8bar", "--json", "--dp-th", "10kPa").stdout)
    assert [p["p_im_target_pa"] for p in a] == [p["p_im_target_pa"] for p in b] == \
        [p["p_im_target_pa"] for p in c] == [40e3, 60e3, 80e3]
