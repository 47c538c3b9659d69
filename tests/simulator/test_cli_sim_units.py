"""`cellctl sim steady --p-im` takes bar; kPa given by habit (export and sweep take kPa) is named."""

import subprocess
import sys


def test_kpa_given_to_sim_steady_names_the_unit():
    res = subprocess.run([sys.executable, "-m", "cellctl.cli", "sim", "steady", "--p-im", "40:160:20"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cellctl: error: --p-im:"), res.stderr
    assert "'40:160:20'" in lines[0] and "bar, not kPa" in lines[0]
