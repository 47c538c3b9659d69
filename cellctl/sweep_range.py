"""The manifold-pressure range of a sweep when the user gives none.

``cellctl sweep``, the validation study and the benchmarks all sweep from 30 kPa up to
:func:`default_p_max_pa`: what the engine's limits and its steady-state reach allow at
the sweep's speed, cams and throttle reserve.
"""

from __future__ import annotations


def default_p_max_pa(engine, speed_rpm: float, limits, dp_th_pa: float | None = None,
                     ivo_deg=None, evc_deg=None) -> float:
    """High pressure of a sweep when none is given [Pa]: the engine's full-load curve at
    this speed, kept 15 kPa below the manifold-pressure abort limit, and within what the
    engine holds at steady state here (5 % below it, so the wastegate keeps authority)."""
    import numpy as np

    from cellctl.control.feedforward import max_steady_p_im_pa

    lim = getattr(engine, "limits", None)
    p = 2.0e5
    fl = getattr(lim, "full_load", None)
    if fl is not None:
        p = float(np.interp(speed_rpm, fl.speed_rpm, fl.p_im_max_pa))
    if limits.p_im_max_pa.abort_sweep is not None:
        p = min(p, limits.p_im_max_pa.abort_sweep - 15e3)
    if dp_th_pa is None:
        dp_th_pa = float(getattr(getattr(engine, "control", None), "dp_th_default_pa", 10e3))
    reach = max_steady_p_im_pa(engine, speed_rpm, dp_th_pa=dp_th_pa, ivo_deg=ivo_deg, evc_deg=evc_deg)
    return min(p, 0.95 * reach, reach - 5e3)
