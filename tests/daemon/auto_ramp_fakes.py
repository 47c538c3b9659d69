"""A fake cell whose dual-ramp averages converge like 1/T, for the ramp-search tests.

``eta_v_DRA(p; T) = eta_ss(p) * (1 + C_PCT_S / T / 100)``: with C_PCT_S = 18 % s, two
successive ramps T, 2T differ by 9/T %, so (criterion 0.5 % RMS) the search at 5, 10,
20, 40 s decides on the pair (20 s, 40 s): 40 s.
"""

from __future__ import annotations

import numpy as np

from cellctl.campaign import parse_campaign
from tests.daemon.fakes import campaign_text, fake_analyze

C_PCT_S = 18.0
EXPECTED_RAMP_S = 40.0


def auto_campaign_text(state_dir, port, cams=((10, 10),), **kw) -> str:
    text = campaign_text(state_dir, port, speeds=(2000, 3000), **kw)
    cam_list = ", ".join(f"[{a}, {b}]" for a, b in cams)
    text = text.replace("cam_points = [[10, 10]]", f"cam_points = [{cam_list}]")
    text = text.replace("ramp_s = 3\n", 'ramp_s = 3\nramp_per_speed = { "2000" = "auto" }\n')
    return text + ("[sweeps.auto_ramp]\nstart_ramp_s = 5\nreference_speed_rpm = 2000\nmin_ramp_s = 1\n"
                   "max_ramp_s = 80\n")


def auto_campaign(state_dir, port, **kw):
    return parse_campaign(auto_campaign_text(state_dir, port, **kw), "auto.toml")


def converging_analyze(request: dict) -> dict:
    """fake_analyze plus DRA curves whose error falls like 1/T (see the module docstring)."""
    res = fake_analyze(request)
    t = float(request["definition"]["t_ramp_s"])
    p = np.arange(30e3, 100e3 + 1, 5e3)
    eta_ss = 0.7 + 0.2 * (p - 30e3) / 70e3
    dra = eta_ss * (1 + C_PCT_S / t / 100.0)
    hyst = 0.01 * eta_ss
    res.update(p_im_pa=p.tolist(),
               curves={"observer_tlc": {"up": (dra + hyst).tolist(), "down": (dra - hyst).tolist(),
                                        "dra": dra.tolist()},
                       "observer": {"up": (dra + hyst).tolist(), "down": (dra - hyst).tolist(),
                                    "dra": dra.tolist()}})
    res["quality"]["thermal_lag"] = {"applied": True, "reason": ""}
    return res


def anchored_analyze(offset_pct: float):
    """converging_analyze plus, for a sweep whose definition holds check-point levels, the
    steady points the worker would compute: ``eta_ss`` off by ``offset_pct`` (0: the truth
    the curves converge to; a few %: the curves sit on a plateau the points expose)."""
    def analyze(request: dict) -> dict:
        res = converging_analyze(request)
        for p in request["definition"].get("check_points_pa") or []:
            eta = (0.7 + 0.2 * (p - 30e3) / 70e3) * (1 + offset_pct / 100.0)
            res.setdefault("check_points", []).append(
                {"p_im_pa": p, "level_pa": p, "eta_v": eta, "eta_v_se": 1e-4 * eta, "steady": True, "hold_s": 30.0})
        return res
    return analyze
