"""A reference that covers less than the swept grid never makes a pass (issue 13, item 2).

Before: the simulator reference dropped the p_im points the steady state did not settle
at, the errors were taken over the rest, and ``validate`` scored 19 of 37 points "pass".
"""

import numpy as np

from sweeps.metrics import covers_sweep, meets_success
from sweeps.sweep_result import ReferenceCurve


def test_coverage_counts_grid_points_next_to_a_missing_reference_point_as_uncovered():
    ref = ReferenceCurve(np.array([30e3, 40e3, 50e3, 60e3]), np.array([0.8, 0.82, np.nan, 0.86]))
    grid = np.array([30e3, 35e3, 40e3, 45e3, 50e3, 55e3, 60e3, 70e3])
    # 30, 35, 40, 60 covered; 45-55 touch the NaN; 70 is beyond the reference
    assert ref.coverage_of(grid) == 4 / 8
    assert ReferenceCurve(grid, np.full(grid.size, 0.9)).coverage_of(grid) == 1.0


def test_partial_coverage_is_never_a_pass_however_small_the_errors():
    assert meets_success(0.1, 0.2, reference_coverage=1.0)
    assert not meets_success(0.1, 0.2, reference_coverage=19 / 37)
    assert not meets_success(0.1, 0.2, reference_coverage=float("nan"))
    assert covers_sweep(None) and not covers_sweep(0.99)
