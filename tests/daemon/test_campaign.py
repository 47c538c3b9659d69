"""Campaign file and pre-flight: every mistake is one line naming the field and the value."""

import subprocess
import sys

import pytest

from cellctl.campaign import demo_campaign_path, load_campaign, parse_campaign
from cellctl.errors import UserError
from cellctl.preflight import build_plan, sweep_id_for

BASE = 'name = "c"\n[sweeps]\nspeeds_rpm = [1500, 3000]\ncam_points = [[10, 10]]\n'


def err(text: str) -> str:
    with pytest.raises(UserError) as e:
        parse_campaign(text, "c.toml")
    return str(e.value)


@pytest.mark.parametrize("extra,expected", [
    ("foo = 1\n", "c.toml: sweeps.foo: unknown setting"),
    ("smoothing = 1.5\n", "c.toml: sweeps.smoothing: Input should be less than or equal to 1 (got 1.5)"),
    ("ramp_per_speed = {\"2000\" = 30}\n", "c.toml: sweeps.ramp_per_speed[2000]: 2000 rpm is not in speeds_rpm"),
])
def test_errors_name_field_and_value(extra, expected):
    assert err(BASE + extra) == expected


def test_bad_speed_and_cam_and_endpoint_are_named():
    assert err('name="c"\n[sweeps]\nspeeds_rpm=[1000, -5]\n') == \
        "c.toml: sweeps.speeds_rpm[1]: -5 rpm must be positive"
    assert "sweeps.cam_points[0]" in err('name="c"\n[sweeps]\nspeeds_rpm=[1000]\ncam_points=[[1,2,3]]\n')
    assert "not loopback" in err(BASE + '[operator]\nendpoints = ["tcp/192.168.1.5:7447"]\n')
    assert "not valid TOML" in err("name = \n")
    assert err('name = "c"\n') == "c.toml: sweeps: required setting is missing"


def test_port_0_is_refused_not_left_waiting_for_a_worker_that_cannot_connect(tmp_path):
    """`--listen tcp/127.0.0.1:0` bound some port, and the daemon's worker, connecting to
    port 0, never analysed: the run waited for ever. A one-line error instead."""
    assert "the port must be 1-65535" in err(BASE + '[operator]\nendpoints = ["tcp/127.0.0.1:0"]\n')
    camp = tmp_path / "c.toml"
    camp.write_text(BASE)
    out = subprocess.run([sys.executable, "-m", "cellctl.cli", "run", str(camp), "--listen", "tcp/127.0.0.1:0",
                          "--state-dir", str(tmp_path / "s")], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "the port must be 1-65535" in out.stderr + out.stdout
    assert "Traceback" not in out.stderr


def test_remote_endpoint_allowed_only_when_asked():
    c = parse_campaign(BASE + '[operator]\nendpoints = ["tcp/0.0.0.0:7447"]\nallow_remote = true\n', "c")
    assert c.operator.endpoints == ["tcp/0.0.0.0:7447"]


def test_ramp_rule_and_per_speed_values():
    c = parse_campaign(BASE + "ramp_s = 30\nramp_rules = [{below_rpm = 2000, ramp_s = 120}]\n"
                       "[sweeps.pressure_per_speed]\n3000 = {p_min_pa = 45000, p_max_pa = 150000}\n", "c")
    assert c.sweeps.ramp_for(1500) == 120 and c.sweeps.ramp_for(3000) == 30
    plan = build_plan(c)
    assert not plan.violations
    by_speed = {s.definition["speed_rpm"]: s.definition for s in plan.sweeps}
    assert by_speed[1500]["t_ramp_s"] == 120 and by_speed[3000]["t_ramp_s"] == 30
    assert by_speed[3000]["p_min_pa"] == 45000 and by_speed[3000]["p_max_pa"] == 150000
    # durations follow (9.3): 2 t_low + t_high + 2 t_ramp
    s = next(p for p in plan.sweeps if p.definition["speed_rpm"] == 1500)
    assert s.duration_s == pytest.approx(2 * 5 + 5 + 2 * 120)


def test_preflight_names_every_violation():
    c = parse_campaign('name="c"\n[sweeps]\nspeeds_rpm=[2000, 3000, 4500, 9000]\n'
                       'cam_points=[[10, 10], [10, 55]]\n[sweeps.pressure_per_speed]\n'
                       '3000 = {p_min_pa = 40000, p_max_pa = 260000}\n', "c")
    plan = build_plan(c)
    assert "sweeps.speeds_rpm[3]: 9000 rpm exceeds engine limit 6500" in plan.violations
    assert any(v.startswith("sweeps.cam_points[1]: EVC 55") for v in plan.violations)
    assert any(v.startswith("sweeps.pressure_per_speed[3000].p_max_pa: 260000 Pa") for v in plan.violations)
    with pytest.raises(UserError, match="pre-flight failed: sweeps.speeds_rpm"):
        plan.check()


def test_campaign_limit_tighter_than_engine():
    c = parse_campaign(BASE + "[limits]\nspeed_max_rpm = 2500\n", "c")
    assert build_plan(c).violations == ["sweeps.speeds_rpm[1]: 3000 rpm exceeds campaign limit 2500"]


def test_sweep_ids_are_stable_and_unique():
    assert sweep_id_for(3000, 10, -5.5) == "n3000_ivo10_evcm5p5"
    plan = build_plan(load_campaign(demo_campaign_path()))
    ids = [s.sweep_id for s in plan.sweeps]
    assert len(set(ids)) == len(ids) == 4 and not plan.violations


def test_run_refuses_failing_campaign_with_exit_2(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text(f'name = "bad"\nstate_dir = "{tmp_path / "st"}"\n[sweeps]\nspeeds_rpm = [3000, 9000]\n')
    res = subprocess.run([sys.executable, "-m", "cellctl.cli", "run", str(f)], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 2
    assert res.stderr.strip() == ("cellctl: error: pre-flight failed: sweeps.speeds_rpm[1]: 9000 rpm "
                                  "exceeds engine limit 6500")
    assert not (tmp_path / "st").exists()  # nothing was created, nothing moved


def test_plan_command_lists_sweeps_duration_and_violations(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('name = "c"\n[adapter]\npace = "x10"\n[sweeps]\nspeeds_rpm = [2000, 3000]\n'
                 'cam_points = [[10, 10]]\nramp_s = 30\nt_low_s = 5\nt_high_s = 5\n')
    env = {"COLUMNS": "120", "PATH": "/usr/bin:/bin"}
    res = subprocess.run([sys.executable, "-m", "cellctl.cli", "plan", str(f)], capture_output=True,
                         text=True, timeout=120, env=env)
    assert res.returncode == 0, res.stderr
    assert "n2000_ivo10_evc10" in res.stdout and "n3000_ivo10_evc10" in res.stdout
    # 2 x (sweep (9.3) 2*5 + 5 + 2*30 = 75 s, + 2 s settle + 5 s move) = 164 s
    assert "estimated cell time 0:02:44" in res.stdout
    assert "at pace x10: finishes around" in res.stdout and "pre-flight passed" in res.stdout
    f.write_text(f.read_text().replace("[2000, 3000]", "[2000, 3000, 7000]"))
    res = subprocess.run([sys.executable, "-m", "cellctl.cli", "plan", str(f)], capture_output=True,
                         text=True, timeout=120, env=env)
    assert res.returncode == 2
    assert "sweeps.speeds_rpm[2]: 7000 rpm exceeds engine limit 6500" in res.stdout


def test_campaign_feedforward_and_calibration_file_are_checked(tmp_path):
    assert parse_campaign(BASE, "c").control.feedforward == "learned"  # a real cell's, by default
    assert parse_campaign(BASE + '[control]\nfeedforward = "exact"\n', "c").control.feedforward == "exact"
    assert "control.feedforward" in err(BASE + '[control]\nfeedforward = "perfect"\n')
    bad = tmp_path / "cal.json"
    bad.write_text("{}")
    c = parse_campaign(BASE + f'[analysis]\ncalibration = "{bad}"\n', "c")
    (v,) = build_plan(c).violations
    assert v.startswith("analysis.calibration: calibration:") and "thermocouple_tau_s" in v
