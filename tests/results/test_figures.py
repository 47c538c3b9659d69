"""Per-sweep and map figures exist, are real PNGs and show the gaps."""

from __future__ import annotations

import numpy as np

from cellctl.report.figures import fig_map, map_figures, sweep_figures
from tests.results.conftest import is_png, synthetic_sweep


def test_sweep_figures_are_non_empty_pngs(tmp_path):
    rec, res = synthetic_sweep()
    figs = sweep_figures(rec, res, tmp_path)
    assert set(figs) == {"tracking", "actuators", "hysteresis", "residuals"}
    for path in figs.values():
        assert is_png(path), path


def test_result_without_recording_or_traces_still_draws(tmp_path):
    _, res = synthetic_sweep()
    res.traces, res.reference, res.errors = None, None, {}
    del res.curves["actual"]
    figs = sweep_figures(None, res, tmp_path, stem="bare")
    assert set(figs) == {"hysteresis", "residuals"} and all(is_png(p) for p in figs.values())


def test_map_figure_per_cam_point_and_gap_is_drawn_differently(gappy_map, full_map, tmp_path):
    paths = map_figures(gappy_map, tmp_path, notes={1: {3000.0: "sweep failed"}}, curves=True)
    assert [p.name for p in paths] == ["map_ivo20_evc10.png", "map_ivo20_evc10_curves.png",
                                       "map_ivom10.5_evc5.png", "map_ivom10.5_evc5_curves.png"]
    assert all(is_png(p) for p in paths)
    # The failed 3000 rpm column must look different from the same map with data there.
    import matplotlib.image as mpimg

    full = fig_map(full_map, 1, tmp_path / "full.png")
    a, b = mpimg.imread(paths[2]), mpimg.imread(full)
    assert a.shape == b.shape
    assert np.mean(np.abs(a - b)) > 0.01


def test_ramp_bands_follow_the_breakpoints_as_the_schedule_writes_them():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cellctl.report.figures import _shade_ramps

    for bp in ([0, 3, None, 63, 66, None, 126, 129],  # list, never crosses ambient
               {"t0": 0, "t1": 3, "t2": None, "t3": 63, "t4": 66, "t5": None, "t6": 126, "t7": 129}):
        fig, ax = plt.subplots()
        _shade_ramps(ax, {"sweep": {"breakpoints_s": bp}})
        spans = sorted((p.get_x(), p.get_x() + p.get_width()) for p in ax.patches)
        assert spans == [(3, 63), (66, 126)]
        plt.close(fig)
