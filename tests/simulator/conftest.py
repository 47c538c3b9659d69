"""Shared fixtures: the default engine, and a copy of it with noise-free instruments."""

import pytest

from simulator import load_engine


def quiet(eng):
    """The engine with every random sensor error switched off (dynamics kept)."""
    se = eng.sensors.model_copy(update=dict(
        maf_noise_frac=0.0, maf_pulsation_frac=0.0, cycle_variation_frac=0.0,
        firing_ripple_frac=0.0, pressure_noise_frac_of_range=0.0, p_amb_noise_pa=0.0,
        tc_noise_k=0.0, speed_noise_rpm=0.0, turbo_speed_noise_rpm=0.0))
    return eng.model_copy(update={"sensors": se, "sha256": eng.sha256 + "-quiet"})


def with_changes(eng, **sections):
    """Copy of ``eng`` with fields replaced: with_changes(eng, gas_dynamics={"enabled": False})."""
    upd = {name: getattr(eng, name).model_copy(update=vals) for name, vals in sections.items()}
    tag = "-" + "-".join(f"{k}{sorted(v.items())}" for k, v in sections.items())
    return eng.model_copy(update={**upd, "sha256": eng.sha256 + tag})


@pytest.fixture(scope="session")
def engine():
    return load_engine()


@pytest.fixture(scope="session")
def quiet_engine(engine):
    return quiet(engine)
