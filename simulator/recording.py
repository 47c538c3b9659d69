"""``run_schedule``: drive the simulator with a controller and record every channel.

The recording is the schema's in-memory form (docs/architecture.md): a DataFrame with
``time_s``, the sensor and actuator channels as measured, the target channels if the
controller provides them, the truth channels, and ``attrs["metadata"]``.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import pandas as pd

from simulator.engine_sim import Actuators, EngineSimulator
from simulator.model import TRUTH_CHANNELS
from simulator.sensors import CHANNELS

TARGETS = ("p_im_target_pa", "p_boost_target_pa")

Controller = Callable[[float, dict], Actuators]


def run_schedule(sim: EngineSimulator, duration_s: float, controller: Controller,
                 sample_rate_hz: float = 100.0, progress: Callable[[float], None] | None = None
                 ) -> pd.DataFrame:
    """Run ``controller`` at ``sample_rate_hz`` for ``duration_s`` and record.

    Each sample k at t = t0 + k/rate: read the sensors, call ``controller(t, sensors)``,
    command its Actuators, record the readings, the truth and the targets, then advance
    one period. A controller object with a ``targets`` dict attribute (schema TARGET
    channels) has it recorded each sample; one with a ``sweep`` dict attribute has it put
    in the metadata. ``progress(fraction)`` is called about once per simulated second.

    Returns
    -------
    DataFrame, one row per sample, ``attrs["metadata"]`` per sweeps.schema.METADATA_KEYS.
    """
    if not (sample_rate_hz > 0):
        raise ValueError(f"run_schedule: sample_rate_hz must be > 0 (got {sample_rate_hz!r})")
    period = 1.0 / sample_rate_hz
    n = int(round(duration_s * sample_rate_hz))
    cols = ("time_s",) + CHANNELS + TARGETS + TRUTH_CHANNELS
    data = np.full((n, len(cols)), np.nan)
    t0 = sim.time_s
    n_sens = len(CHANNELS)
    j_tgt = 1 + n_sens
    j_tru = j_tgt + len(TARGETS)
    every = max(1, int(sample_rate_hz))
    for k in range(n):
        s = sim.sensors()
        row = data[k]
        row[1:j_tgt] = [s[c] for c in CHANNELS]  # before the controller sees (and may edit) it
        t = sim.time_s - t0
        act = controller(t, s)
        sim.command(act)
        row[0] = t
        tg = getattr(controller, "targets", None)
        if tg:
            for i, name in enumerate(TARGETS):
                if name in tg:
                    row[j_tgt + i] = tg[name]
        row[j_tru:] = list(sim.truth().values())
        sim.advance(period)
        if progress is not None and k % every == 0:
            progress(k / n)
    df = pd.DataFrame(data, columns=list(cols))
    if df[list(TARGETS)].isna().all().all():
        df = df.drop(columns=list(TARGETS))
    meta = sim.metadata()
    meta["sample_rate_hz"] = float(sample_rate_hz)
    meta["sweep"] = getattr(controller, "sweep", None)
    df.attrs["metadata"] = meta
    return df
