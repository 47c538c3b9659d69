"""One pressure convention for people: kPa, or an explicit unit, everywhere (issue 13, item 6)."""

import subprocess
import sys

import pytest

from cellctl.campaign import demo_campaign_path, load_campaign, parse_campaign
from cellctl.errors import UserError
from cellctl.units import parse_pressure_axis_pa, parse_pressure_pa


@pytest.mark.parametrize("text,pa", [("150", 150e3), ("150kPa", 150e3), ("1.5bar", 150e3),
                                     ("150000Pa", 150e3), ("1500 mbar", 150e3), ("1500hPa", 150e3),
                                     (150, 150e3), ("1.5e2", 150e3)])
def test_every_spelling_of_150_kpa(text, pa):
    assert parse_pressure_pa(text, "--p") == pytest.approx(pa)


def test_axes_with_units():
    assert parse_pressure_axis_pa("30:50:10", "--p-im") == [30e3, 40e3, 50e3]
    assert parse_pressure_axis_pa("0.3:0.5:0.1bar", "--p-im") == [30e3, 40e3, 50e3]
    assert parse_pressure_axis_pa("40,0.6bar,80000Pa", "--p-im") == [40e3, 60e3, 80e3]
    for bad in ("30-50", "30:50", "1.5 bars", "50:30:10"):
        with pytest.raises(UserError):
            parse_pressure_axis_pa(bad, "--p-im")


BASE = 'name = "x"\n[sweeps]\nspeeds_rpm = [2000]\n'


def test_campaign_kpa_keys_and_old_pa_keys_mean_the_same():
    new = parse_campaign(BASE + 'p_min_kpa = 40\np_max_kpa = "1.6bar"\ndp_th_kpa = 10\n'
                         '[limits]\np_im_max_kpa = 230\n')
    old = parse_campaign(BASE + "p_min_pa = 40000.0\np_max_pa = 160000.0\ndp_th_pa = 10000.0\n"
                         "[limits]\np_im_max_pa = 230000.0\n")
    for c in (new, old):
        assert (c.sweeps.p_min_pa, c.sweeps.p_max_pa, c.sweeps.dp_th_pa) == (40e3, 160e3, 10e3)
        assert c.limits.p_im_max_pa == 230e3
    # the shipped demo campaign is written in kPa (its p_max follows the full-load curve)
    assert load_campaign(demo_campaign_path()).sweeps.p_min_pa == 30e3


def test_campaign_pressure_mistakes_are_one_line():
    with pytest.raises(UserError, match="both p_min_kpa and p_min_pa"):
        parse_campaign(BASE + "p_min_kpa = 40\np_min_pa = 40000.0\n", source="c.toml")
    with pytest.raises(UserError, match=r"c.toml: sweeps.p_max_kpa: unknown pressure unit 'psi'"):
        parse_campaign(BASE + 'p_max_kpa = "23psi"\n', source="c.toml")


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "cellctl.cli", *args], capture_output=True,
                          text=True, timeout=300)


def test_sweep_refuses_bar_where_kpa_is_expected():
    res = _cli("sweep", "--p-min", "0.3", "--ramp", "3")
    assert res.returncode == 2 and res.stderr.count("\n") == 1
    assert "--p-min" in res.stderr and "without a unit is kPa" in res.stderr
