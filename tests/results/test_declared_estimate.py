"""The map uses the estimate the campaign declares (docs/ramp-search.md, "Which estimate"):
``observer_tlc`` for a ramp search with it, the plain observer per sweep where the
thermal-lag correction was refused or is missing, and every such cell says so."""

from __future__ import annotations

import types
from pathlib import Path

import numpy as np

from cellctl.export import resample_map
from cellctl.export.csv import write_csv
from cellctl.report.state import _estimate_of, campaign_map, declared_estimate, load_state

CAMPAIGNS = Path(__file__).resolve().parents[2] / "cellctl" / "campaigns"


def _state_with(toml_text):
    return types.SimpleNamespace(campaign=types.SimpleNamespace(campaign_toml=toml_text))


def test_an_auto_ramp_campaign_declares_its_search_estimate_and_a_fixed_one_the_observer():
    auto = (CAMPAIGNS / "auto_ramp.toml").read_text()
    assert declared_estimate(_state_with(auto)) == "observer_tlc"
    fixed = auto.replace('ramp_s = "auto"', "ramp_s = 60")
    assert declared_estimate(_state_with(fixed)) == "observer"
    assert declared_estimate(_state_with(auto.replace('estimate = "observer_tlc"', 'estimate = "observer"'))) \
        == "observer"
    assert declared_estimate(_state_with(None)) == "observer"


def test_a_refused_correction_falls_back_to_the_observer_with_the_reason():
    def result(applied, reason=""):
        return types.SimpleNamespace(curves={"observer": {}, "observer_tlc": {}},
                                     quality=types.SimpleNamespace(thermal_lag={"applied": applied,
                                                                                "reason": reason}))
    assert _estimate_of(result(True), "observer_tlc") == ("observer_tlc", "")
    m, why = _estimate_of(result(False, "time constant at the edge"), "observer_tlc")
    assert m == "observer" and "refused: time constant at the edge" in why
    assert _estimate_of(result(False), "maf") == ("maf", "")


def test_results_without_the_correction_map_their_observer_curve_and_say_so(state_dir, tmp_path):
    state = load_state(state_dir)
    plain = campaign_map(state, "observer")
    state = load_state(state_dir)
    tlc = campaign_map(state, "observer_tlc")
    assert tlc.method == "observer_tlc"
    np.testing.assert_array_equal(np.asarray(tlc.eta_v), np.asarray(plain.eta_v))
    measured = np.asarray(tlc.provenance, dtype=object) != ""
    assert measured.any()
    assert all(str(m).startswith("observer (no thermal-lag result") for m in np.asarray(tlc.cell_method)[measured])
    csv = write_csv(resample_map(tlc), tmp_path / "m.csv").read_text()
    rows = [r for r in csv.splitlines() if r and not r.startswith("#")][1:]
    with_data = [r for r in rows if r.split(",")[4]]
    assert with_data and all(r.endswith("observer (no thermal-lag result)") for r in with_data)


def test_the_consoles_map_is_the_estimate_the_campaign_declares(state_dir, tmp_path):
    """cell/<id>/map (cellctl.status_data) follows the report's rule: an auto campaign's map
    is its search estimate, and a sweep without the correction says it is the observer's."""
    import shutil
    import sqlite3

    from cellctl.status_data import map_document

    plain = map_document(state_dir)
    assert plain["method"] == "observer" and plain["cells"]
    assert all(c["source"].split()[1] == "observer" for c in plain["cells"])
    auto_dir = tmp_path / "auto"
    shutil.copytree(state_dir, auto_dir)
    with sqlite3.connect(auto_dir / "journal.sqlite") as db:
        db.execute("UPDATE campaign SET campaign_toml=?", ((CAMPAIGNS / "auto_ramp.toml").read_text(),))
    auto = map_document(auto_dir)
    assert auto["method"] == "observer_tlc"
    assert [c["eta_v"] for c in auto["cells"]] == [c["eta_v"] for c in plain["cells"]]
    assert all("observer DRA (the observer_tlc correction was refused)" in c["source"] for c in auto["cells"])
