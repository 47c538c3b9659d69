"""The pieces of adapters.base that do not need a cell: quality flags, pace, command checks."""

from __future__ import annotations

import math
import time

import pytest

from adapters.base import (ActuatorCommand, AdapterConfigError, CommandError, Quality, check_command, parse_pace,
                           quality_of)
from adapters.pacing import Pacer
from sweeps import schema


def test_quality_uses_the_schema_range_and_nan_is_stale():
    ch = schema.CHANNELS["p_im_pa"]
    assert quality_of("p_im_pa", 0.5 * (ch.lo + ch.hi)) is Quality.OK
    assert quality_of("p_im_pa", ch.hi * 1.01) is Quality.OUT_OF_RANGE
    assert quality_of("p_im_pa", ch.lo * 0.99) is Quality.OUT_OF_RANGE
    assert quality_of("p_im_pa", math.nan) is Quality.STALE
    assert quality_of("true_eta_v", 7.0) is Quality.OK  # no range declared


@pytest.mark.parametrize("text, factor", [("max", math.inf), ("realtime", 1.0), ("x10", 10.0), ("x0.5", 0.5), (4, 4.0)])
def test_parse_pace(text, factor):
    assert parse_pace(text) == factor


@pytest.mark.parametrize("text", ["fast", "x0", "x-1", "", "xx", 0])
def test_bad_pace_is_a_config_error(text):
    with pytest.raises(AdapterConfigError):
        parse_pace(text)


def test_paced_ticks_take_at_least_their_wall_time_and_max_never_sleeps():
    p = Pacer("x10", 0.01)  # 1 ms of wall time per tick
    t0 = time.monotonic()
    for _ in range(20):
        p.tick()
    assert time.monotonic() - t0 >= 0.019
    q = Pacer("max", 10.0)
    t0 = time.monotonic()
    for _ in range(1000):
        q.tick()
    assert time.monotonic() - t0 < 1.0  # would be 10 000 s if it slept


def test_check_command_accepts_none_cams_and_rejects_non_numbers():
    check_command(ActuatorCommand(2000.0, 10.0, 0.5))
    with pytest.raises(CommandError, match="finite"):
        check_command(ActuatorCommand(2000.0, "10", 0.5))  # type: ignore[arg-type]
    with pytest.raises(CommandError, match="wastegate"):
        check_command(ActuatorCommand(2000.0, 10.0, -0.1))
