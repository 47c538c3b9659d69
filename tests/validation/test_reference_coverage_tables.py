"""``cellctl validate``'s tables refuse "pass" on a partial reference (issue 13, item 2)."""

import io

import numpy as np

from rich.console import Console

from cellctl.sim_reference import simulator_reference
from cellctl.validation.recommend import passes, recommend
from cellctl.validation.tables import markdown_report, print_report


def _study(coverage):
    rows = [{"speed_rpm": 2000.0, "ramp_s": 30.0, "smoothing": 0.2, "method": m, "ramp": r,
             "rmse_pct": 0.3, "mae_pct": 0.6, "ramp_down_s": None, "kind": "grid",
             "reference_coverage": coverage}
            for m in ("actual", "observer", "observer_tlc", "observer_uie", "maf") for r in ("up", "down", "dra")]
    return {"engine": "i6_3l0", "config": {"smoothings": [0.2]}, "rows": rows, "cases": [],
            "recommended": [], "wall_s": 1.0, "workers": 1}


def test_partial_reference_fails_in_both_tables_and_the_recommendation():
    full, partial = _study(1.0), _study(19 / 37)
    assert "| pass | pass | 100 % |" in markdown_report(full)  # observer, observer + TLC, coverage
    md = markdown_report(partial)
    assert "fail (partial reference) | fail (partial reference) | 51 % |" in md and "| pass |" not in md
    buf = io.StringIO()
    print_report(partial, console=Console(file=buf, width=200))
    text = buf.getvalue()
    assert "fail: partial ref." in text and "covers only 51 %" in text
    assert not passes(0.3, 0.6, 19 / 37) and passes(0.3, 0.6, 1.0)
    assert recommend(partial["rows"])[2000.0]["observer"].ramp_s is None
    assert recommend(full["rows"])[2000.0]["observer"].ramp_s == 30.0


def test_simulator_reference_keeps_the_unsettled_points_as_gaps():
    # 1000 rpm on the default engine: full load is ~1 bar, so 1.3-2 bar does not settle
    p = np.linspace(30e3, 200e3, 18)
    ref, note = simulator_reference({}, 1000.0, 10.0, 10.0, p)
    cov = ref.coverage_of(p)
    assert 0.3 < cov < 0.9
    assert "no pass" in note and "does not settle" in note


