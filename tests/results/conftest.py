"""Fixtures of the results tests: small eta_v maps with known values and gaps."""

from __future__ import annotations

import types

import numpy as np
import pytest


def make_map(speeds_rpm, p_im_pa, cam_points, eta_fn, gaps=(), method="observer"):
    """An eta_v map with the attributes of sweeps.maps.EtaVMap (docs/architecture.md).

    ``eta_fn(cam_index, speed_rpm, p_im_pa) -> eta_v``; ``gaps``: (cam, speed index,
    p index or slice) cells set to NaN (no data).
    """
    speeds_rpm = np.asarray(speeds_rpm, float)
    p_im_pa = np.asarray(p_im_pa, float)
    n_cam = len(cam_points)
    eta = np.array([[[eta_fn(c, n, p) for p in p_im_pa] for n in speeds_rpm] for c in range(n_cam)])
    for c, s, j in gaps:
        eta[c, s, j] = np.nan
    coverage = np.where(np.isnan(eta), 0.0, 40.0)
    provenance = np.empty(eta.shape, dtype=object)
    for c in range(n_cam):
        for s in range(speeds_rpm.size):
            provenance[c, s, :] = f"c{c}-{int(speeds_rpm[s])}"
    provenance[np.isnan(eta)] = ""
    try:
        from sweeps.maps import EtaVMap  # the real class once it has landed
    except ImportError:
        EtaVMap = None
    fields = dict(speeds_rpm=speeds_rpm, p_im_pa=p_im_pa, cam_points=list(cam_points), eta_v=eta,
                  coverage=coverage, provenance=provenance, method=method)
    if EtaVMap is not None:
        try:
            return EtaVMap(**fields)
        except TypeError:
            pass
    return types.SimpleNamespace(**fields)


def smooth_eta(c, n, p):
    """A plausible, non-linear eta_v surface (values 0.6 .. 1.0)."""
    return 0.78 + 0.04 * c + 0.08 * np.sin(n / 2500.0) + 0.06 * np.tanh((p - 1.0e5) / 6e4) \
        + 1e-7 * n * p / 1e3 / 1e3


SPEEDS = [1000.0, 2000.0, 3000.0, 4000.0]
P_GRID = np.arange(30e3, 200e3 + 1, 10e3)
CAMS = [(20.0, 10.0), (-10.5, 5.0)]


@pytest.fixture
def full_map():
    return make_map(SPEEDS, P_GRID, CAMS, smooth_eta)


@pytest.fixture
def gappy_map():
    """Cam 0: 1000 rpm cannot reach the top 4 pressures; cam 1: the 3000 rpm sweep failed."""
    return make_map(SPEEDS, P_GRID, CAMS, smooth_eta,
                    gaps=[(0, 0, slice(-4, None)), (1, 2, slice(None))])
