"""``cellctl plan``: reachability of every sweep, ``--json``, no truncation when piped
(issue 13, items 4 and 7).

Before: a campaign at IVO 35 / EVC 35 planned as "every target within the limits",
and all its sweeps then failed with "operating point not stable within 60 s": with that
overlap the closed throttle cannot pull p_im down to the 30 kPa start.
"""

import json
import subprocess
import sys

CAMPAIGN = """
name = "cam35"
[sweeps]
speeds_rpm = [2000, 3000]
cam_points = [[10.0, 10.0], [35.0, 35.0]]
p_min_kpa = 30
p_max_kpa = 90
"""


def _plan(tmp_path, *args):
    path = tmp_path / "cam35.toml"
    path.write_text(CAMPAIGN)
    return subprocess.run([sys.executable, "-m", "cellctl.cli", "plan", str(path), *args],
                          capture_output=True, text=True, timeout=300)


def test_plan_json_names_the_sweeps_that_will_not_start(tmp_path):
    res = _plan(tmp_path, "--json")
    assert res.returncode == 0, res.stderr
    d = json.loads(res.stdout)
    assert d["n_sweeps"] == 4 and d["passed"] is True
    assert sorted(d["will_not_start"]) == ["n2000_ivo35_evc35", "n3000_ivo35_evc35"]
    rows = {r["sweep_id"]: r for r in d["sweeps"]}
    assert rows["n3000_ivo10_evc10"]["reachable"] is True
    problem = rows["n3000_ivo35_evc35"]["problem"]
    assert "will not start" in problem and "settles at" in problem and "raise p_min" in problem
    assert rows["n3000_ivo10_evc10"]["starts_after_s"] > 0 or rows["n2000_ivo10_evc10"]["starts_after_s"] > 0


def test_plan_piped_keeps_every_column_and_says_which_sweeps_fail(tmp_path):
    res = _plan(tmp_path)  # stdout is a pipe here: rich would assume 80 columns
    assert res.returncode == 0, res.stderr
    assert "…" not in res.stdout
    for sid in ("n2000_ivo10_evc10", "n3000_ivo35_evc35"):
        assert sid in res.stdout
    assert "2 sweep(s) will not start" in res.stdout and "NO: start" in res.stdout
