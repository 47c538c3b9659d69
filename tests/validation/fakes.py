"""Hand-made case outcomes: errors that fall as 1/ramp time, so the right answers are known.

Module-level functions, so they pickle into the study's worker processes.
"""

from cellctl.validation.study import METHODS, RAMPS, CaseResult, StudyCase

#: error scale [% x s] per method: RMSE = K / ramp_s, MAE = 2.5 K / ramp_s on the DRA;
#: single ramps 3x worse. observer: RMSE < 1 % from ramp > 10 s, MAE < 2 % from > 12.5 s.
K = {"actual": 1.0, "observer": 10.0, "observer_tlc": 4.0, "observer_uie": 15.0, "maf": 100.0}


def fake_case(case: StudyCase) -> CaseResult:
    slow = 3.0 if case.speed_rpm < 1500 else 1.0  # low speed needs a 3x longer ramp
    errors = {}
    for m in METHODS:
        k = K[m] * slow
        if case.ramp_down_s is not None and m == "maf":
            # unequal rates: the MAF filling error no longer cancels in the average
            k *= 1.0 + 10.0 * abs(case.ramp_s - case.ramp_down_s) / case.ramp_s
        errors[m] = {}
        for r in RAMPS:
            f = 1.0 if r == "dra" else 3.0
            errors[m][r] = {"rmse_pct": f * k / case.ramp_s, "mae_pct": 2.5 * f * k / case.ramp_s}
    return CaseResult(case, errors=errors, simulated_s=case.sweep_s, wall_s=0.01)


def failing_case(case: StudyCase) -> CaseResult:
    if case.ramp_s == 10.0:
        raise RuntimeError("controller lost track\nsecond line")
    return fake_case(case)


def flat_case(case: StudyCase) -> CaseResult:
    """A steady error that no ramp time removes (observer DRA RMSE 2 % everywhere)."""
    res = fake_case(case)
    res.errors["observer"]["dra"] = {"rmse_pct": 2.0, "mae_pct": 3.0}
    return res


def seed_noisy_case(case: StudyCase) -> CaseResult:
    """``fake_case`` whose observer errors grow with the seed: x (1 + 0.5 seed).

    At 3000 rpm the observer's DRA MAE is 25 / ramp_s x (1 + 0.5 seed) [%], so over
    seeds 0..3 a 20 s ramp passes in 2, a 30 s ramp in 3, a 60 s ramp in all 4.
    """
    res = fake_case(case)
    k = 1.0 + 0.5 * case.seed
    for r in RAMPS:
        e = res.errors["observer"][r]
        res.errors["observer"][r] = {m: v * k for m, v in e.items()}
    return res


def slow_logged_case(log_path: str, case: StudyCase) -> CaseResult:
    """``fake_case`` after 1 s of work, logging every start to ``log_path`` as
    ``ramp_s pid`` (a case re-run after a lost worker shows twice). Bind ``log_path``
    with functools.partial."""
    import os
    import time

    with open(log_path, "a") as fh:
        fh.write(f"{case.ramp_s:g} {os.getpid()}\n")
    time.sleep(1.0)
    return fake_case(case)
