"""Feed-forward as a real cell has it (cellctl.calibration): learnt from a first slow sweep
on the PIDs alone, not the simulator's exact steady state (which stays an option)."""

import numpy as np
import pytest

from cellctl.calibration import LEARN_RAMP_S, resolve_feedforward
from cellctl.sweep_runner import feedforward_for_sweep
from cellctl.validation._case import build_sweep
from cellctl.validation.study import StudyCase


@pytest.fixture(scope="module")
def point():
    return build_sweep(StudyCase(3000.0, 10.0, 0.2))


def test_learned_feedforward_comes_from_the_engines_own_slow_sweep(point):
    eng, limits, sweep = point
    learned = resolve_feedforward("learned", eng, sweep, limits)
    exact = feedforward_for_sweep(eng, sweep)
    assert "learned" in learned.source and f"{LEARN_RAMP_S:g} s" in learned.source
    p = np.linspace(sweep.p_min_pa, 0.9e5, 12)
    th_learned = np.array([learned.throttle(sweep.speed_rpm, x) for x in p])
    th_exact = np.array([exact.throttle(sweep.speed_rpm, x) for x in p])
    # transient data on the PIDs alone: near the steady state, never equal to it
    assert np.max(np.abs(th_learned - th_exact)) > 0.05
    assert np.max(np.abs(th_learned - th_exact)) < 5.0
    assert resolve_feedforward("learned", eng, sweep, limits) is learned  # learnt once per point


def test_other_choices(point):
    eng, limits, sweep = point
    assert resolve_feedforward("exact", eng, sweep, limits) is None  # run_sweep builds the steady-state maps
    assert resolve_feedforward("none", eng, sweep, limits) is False
    with pytest.raises(ValueError, match="perfect"):
        resolve_feedforward("perfect", eng, sweep, limits)
