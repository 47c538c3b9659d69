"""The demo's result tables read stored references that hold null where the steady
state was not reached (the demo crashed on them once the sweeps went into boost)."""

import math

from cellctl.demo import reference_at


def test_reference_with_unreached_points_is_read_without_them():
    ref = {"p_im_pa": [30e3, 60e3, 90e3, 120e3], "eta_v": [0.6, 0.8, None, None]}
    assert math.isclose(reference_at(ref, 45e3), 0.7)
    assert reference_at(ref, 100e3) is None  # beyond what the reference covers: no number


def test_an_empty_or_malformed_reference_gives_no_number():
    assert reference_at({}, 50e3) is None
    assert reference_at({"p_im_pa": [1.0, 2.0], "eta_v": [0.5]}, 1.5) is None
