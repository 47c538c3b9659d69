"""Ramp times found in the cell (``ramp_s = "auto"``): the decision logic, pure and testable.

Without steady-state reference data, the ramp of a speed is lengthened (T0, f T0,
f^2 T0, ...) until two successive dual-ramp averages agree. docs/ramp-search.md
derives the criterion; in short: the DRA error falls roughly like 1/T (measured: the
observer's DRA at 3000 rpm, 2.29 % max at 30 s, 1.21 % at 60 s, 0.49 % at 120 s), so
with e(T) = c/T the difference of two successive curves is

    D = DRA(T) - DRA(f T) = e(T) - e(f T) = (f - 1) e(f T),

i.e. D / (f - 1) estimates the remaining error of the *longer* ramp, which is the ramp
the speed keeps. White measurement noise adds to D in quadrature; it is estimated from
D's own second differences (the systematic part is smooth in p_im) and taken out, so
noise neither fakes agreement at a too-short ramp nor blocks it for ever.

This module knows nothing of the journal or the daemon: :func:`curve_agreement`
compares two curves, :func:`decide` turns a speed's search steps into the next action.
:mod:`cellctl.ramp_search_hook` applies it to a campaign's journal; the quality gate
(:mod:`cellctl.quality_gate`) uses :func:`curve_agreement` and :func:`agrees` too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: fewest common grid points for a comparison (the noise estimate needs second differences)
MIN_COMMON_POINTS = 5


@dataclass(frozen=True)
class Criterion:
    """When two successive ramps count as converged (defaults: docs/ramp-search.md).

    Attributes
    ----------
    rms_pct, max_pct : float
        Largest predicted RMS and max error [%] of the longer ramp's DRA.
    factor : float
        Ratio of successive ramp times (the error model divides D by ``factor - 1``).
    confirm_decay : bool
        Measure the decay exponent ``a`` of ``e ~ T^-a`` from the pair before
        (:func:`decay_exponent`) and predict with ``min(a, 1)``; trust a pair only when
        ``a >= MIN_DECAY_EXPONENT`` (or what is left of D is noise), never the first. A plain observer on a hard cell has a plateau of
        error at short ramps where two curves agree and are both wrong; this stops that.
    max_hysteresis_rms_pct : float or None
        Largest up/down hysteresis [% RMS] of the longer sweep's estimate.
    min_dra_coverage : float or None
        Smallest DRA coverage [0..1] of the longer sweep.
    """

    rms_pct: float = 0.5
    max_pct: float = 1.0
    factor: float = 2.0
    max_hysteresis_rms_pct: float | None = 5.0
    min_dra_coverage: float | None = 0.8
    confirm_decay: bool = True  # see MIN_DECAY_EXPONENT


#: confirm_decay: the systematic difference must shrink at least like T^-0.5 from one pair
#: to the next (1/T would halve it per doubling) for the error model to be trusted
MIN_DECAY_EXPONENT = 0.5
#: confirm_decay: two successive differences must have the same shape over p_im (a T^-a
#: error keeps its shape): their uncentred correlation at least this
MIN_SHAPE_CORRELATION = 0.7


@dataclass(frozen=True)
class Agreement:
    """How far apart two DRA curves are, over their common p_im range.

    ``diff_*``: of ``100 (short - long) / long`` [%] as measured; ``noise_rms_pct``: the
    white-noise part of that difference; ``error_*``: the predicted error of the longer
    curve, ``sqrt(sys^2 / (f^a - 1)^2 + noise^2 / 2)`` and the systematic peak of D
    over ``f^a - 1`` plus the longer curve's own noise peak; ``decay_exponent``: ``a``.
    """

    diff_rms_pct: float
    diff_max_pct: float
    noise_rms_pct: float
    sys_rms_pct: float  # the systematic part of D: sqrt(diff_rms^2 - noise^2)
    error_rms_pct: float
    error_max_pct: float
    n_points: int
    p_lo_pa: float
    p_hi_pa: float
    decay_exponent: float = 1.0
    p_pa: tuple[float, ...] = ()  # where d was taken [Pa]
    d_pct: tuple[float, ...] = ()  # the difference itself [%]

    def describe(self, short_s: float, long_s: float) -> str:
        return (f"DRA({short_s:g} s) vs DRA({long_s:g} s) differ {self.diff_rms_pct:.2f} % RMS / "
                f"{self.diff_max_pct:.2f} % max (noise {self.noise_rms_pct:.2f} %) over "
                f"{self.p_lo_pa / 1e3:.0f}-{self.p_hi_pa / 1e3:.0f} kPa, model e ~ T^-{self.decay_exponent:.2f}: "
                f"predicted error of "
                f"{long_s:g} s {self.error_rms_pct:.2f} % RMS / {self.error_max_pct:.2f} % max")


def curve_agreement(p_short_pa, eta_short, p_long_pa, eta_long, factor: float = 2.0,
                    decay_exponent: float = 1.0) -> Agreement | None:
    """Compare the DRA eta_v of a ramp with that of the next, ``factor`` times longer one.

    Parameters
    ----------
    p_short_pa, eta_short : array_like
        Grid [Pa] and DRA eta_v [-] of the shorter ramp (NaN where not covered).
    p_long_pa, eta_long : array_like
        The same for the longer ramp.
    factor : float
        Ratio of the ramp times (> 1).
    decay_exponent : float
        ``a`` of the error model ``e(T) ~ T^-a``: ``D = (factor^a - 1) e(long)``; 1 unless
        measured from two pairs (:func:`decay_exponent`).

    Returns
    -------
    Agreement, or ``None`` when the two curves share fewer than ``MIN_COMMON_POINTS``
    finite points (nothing to compare: not converged).
    """
    ps, es = np.asarray(p_short_pa, float), np.asarray(eta_short, float)
    pl, el = np.asarray(p_long_pa, float), np.asarray(eta_long, float)
    ok_s, ok_l = np.isfinite(ps) & np.isfinite(es), np.isfinite(pl) & np.isfinite(el) & (el > 0)
    if ok_s.sum() < 2 or ok_l.sum() < 2:
        return None
    ps, es, pl, el = ps[ok_s], es[ok_s], pl[ok_l], el[ok_l]
    lo, hi = max(ps.min(), pl.min()), min(ps.max(), pl.max())
    at = pl[(pl >= lo) & (pl <= hi)]  # the longer curve's own points: it is the one kept
    if at.size < MIN_COMMON_POINTS:
        return None
    long_v = np.interp(at, pl, el)
    d = 100.0 * (np.interp(at, ps, es) - long_v) / long_v
    # white noise: var(d[k-1] - 2 d[k] + d[k+1]) = 6 sigma^2; a smooth (systematic) part
    # contributes little to second differences
    noise = float(np.sqrt(np.mean(np.diff(d, 2) ** 2) / 6.0))
    ms = float(np.mean(d * d))
    sys_ms = max(ms - noise * noise, 0.0)
    g = factor ** decay_exponent - 1.0
    err_rms = math.sqrt(sys_ms / (g * g) + noise * noise / 2.0)
    # the largest difference less what noise alone gives at the largest of n points
    # (sigma sqrt(2 ln n)), plus the longer curve's own noise peak (sigma_long <= sigma /
    # sqrt 2); no smoothing: the largest error is often the edge point (lag at low p_im)
    peak = math.sqrt(2.0 * math.log(at.size))
    sys_max = max(float(np.max(np.abs(d))) - peak * noise, 0.0)
    err_max = sys_max / g + peak * noise / math.sqrt(2.0)
    return Agreement(float(math.sqrt(ms)), float(np.max(np.abs(d))), noise, math.sqrt(sys_ms), err_rms, err_max,
                     int(at.size), float(lo), float(hi), float(decay_exponent), tuple(map(float, at)),
                     tuple(map(float, d)))


def agrees(a: Agreement | None, c: Criterion) -> tuple[bool, str]:
    """(converged, why not) of one comparison against the criterion."""
    if a is None:
        return False, f"fewer than {MIN_COMMON_POINTS} common p_im points"
    problems = []
    if a.error_rms_pct > c.rms_pct:
        problems.append(f"predicted {a.error_rms_pct:.2f} % RMS > {c.rms_pct:g} %")
    if a.error_max_pct > c.max_pct:
        problems.append(f"predicted {a.error_max_pct:.2f} % max > {c.max_pct:g} %")
    return not problems, "; ".join(problems)


@dataclass(frozen=True)
class Step:
    """One search sweep of a speed, as the decision needs it.

    ``status``: ``pending`` (not yet run or analysed), ``analysed`` or ``failed``.
    ``estimate``: which eta_v estimate ``eta_v_dra`` is (observer_tlc, or observer where
    the thermal-lag model was refused for this sweep).
    """

    sweep_id: str
    ramp_s: float
    status: str
    p_im_pa: tuple[float, ...] = ()
    eta_v_dra: tuple[float, ...] = ()
    hysteresis_rms_pct: float | None = None
    dra_coverage: float | None = None
    estimate: str = "observer"


@dataclass(frozen=True)
class CheckPoint:
    """One steady-state check point of a speed, measured in the cell (``check_points = N``).

    ``eta_v`` is (5.13) of the held point's mean MAF flow (at steady state the cylinder
    flow, :func:`sweeps.check_points.check_point_eta_v`), ``eta_v_se`` its standard error;
    ``steady``: the thermal steady-state test passed before the hold ended (a point that
    never settled is not used).
    """

    p_im_pa: float
    eta_v: float
    eta_v_se: float = 0.0
    steady: bool = True


#: a check point's own noise allowed for: |e_k| less this many of its relative standard errors
CHECK_POINT_SE_ALLOWANCE = 2.0


@dataclass(frozen=True)
class Anchor:
    """How far a DRA curve is from the steady check points inside its p_im range.

    ``worst_pct``/``worst_p_pa``: the largest deviation (less the point's noise allowance)
    and where; ``rms_pct``: RMS of the same over the ``n_points`` compared.
    """

    worst_pct: float
    worst_p_pa: float
    rms_pct: float
    n_points: int

    def describe(self) -> str:
        return f"worst {self.worst_pct:.2f} % at {self.worst_p_pa / 1e3:.0f} kPa, RMS {self.rms_pct:.2f} %"


def check_point_anchor(p_im_pa, eta_v_dra, points) -> Anchor | None:
    """Deviation of a DRA curve from steady check points, ``e_k = 100 (DRA(p_k) - ss_k) / ss_k``.

    Parameters
    ----------
    p_im_pa, eta_v_dra : array_like
        The curve's grid [Pa] and DRA eta_v [-] (NaN where not covered).
    points : iterable of CheckPoint
        Only steady points with a finite eta_v inside the curve's finite p_im range count.

    Returns
    -------
    Anchor, or ``None`` when no point can be compared. Each ``|e_k|`` is reduced by
    ``CHECK_POINT_SE_ALLOWANCE`` times the point's relative standard error (floored at 0):
    a point's own noise is not the curve's error.
    """
    p, e = np.asarray(p_im_pa, float), np.asarray(eta_v_dra, float)
    ok = np.isfinite(p) & np.isfinite(e)
    if ok.sum() < 2:
        return None
    p, e = p[ok], e[ok]
    devs = []
    for cp in points:
        if not (cp.steady and math.isfinite(cp.eta_v) and cp.eta_v > 0 and p.min() <= cp.p_im_pa <= p.max()):
            continue
        e_k = 100.0 * (float(np.interp(cp.p_im_pa, p, e)) - cp.eta_v) / cp.eta_v
        se_pct = 100.0 * cp.eta_v_se / cp.eta_v if math.isfinite(cp.eta_v_se) else 0.0
        devs.append((max(abs(e_k) - CHECK_POINT_SE_ALLOWANCE * se_pct, 0.0), cp.p_im_pa))
    if not devs:
        return None
    worst, at = max(devs)
    rms = math.sqrt(sum(d * d for d, _ in devs) / len(devs))
    return Anchor(worst, at, rms, len(devs))


@dataclass(frozen=True)
class Decision:
    """What to do next at one speed.

    ``action``: ``wait`` (a step is still out), ``extend`` (queue ``ramp_s``),
    ``decided`` (``ramp_s`` from ``sweep_id`` is the speed's ramp) or ``gave_up``
    (no agreement up to the longest ramp: ``ramp_s`` is the longest one, said so).
    """

    action: str
    ramp_s: float | None = None
    sweep_id: str | None = None
    reason: str = ""
    agreement: Agreement | None = None


def gate_problems(step: Step, c: Criterion) -> list[str]:
    """The quality gate's checks (hysteresis, DRA coverage) on one analysed step."""
    out = []
    if c.max_hysteresis_rms_pct is not None:
        h = step.hysteresis_rms_pct
        if h is None or not math.isfinite(h):
            out.append("hysteresis not available")
        elif h > c.max_hysteresis_rms_pct:
            out.append(f"hysteresis {h:.2f} % RMS > {c.max_hysteresis_rms_pct:g} %")
    if c.min_dra_coverage is not None:
        cov = step.dra_coverage
        if cov is None or not math.isfinite(cov):
            out.append("DRA coverage not available")
        elif cov < c.min_dra_coverage:
            out.append(f"DRA coverage {cov:.0%} < {c.min_dra_coverage:.0%}")
    return out


def next_ramp_s(ramp_s: float, c: Criterion, max_ramp_s: float) -> float:
    """The ramp after ``ramp_s``: ``factor`` times longer, at most ``max_ramp_s``."""
    t = ramp_s * c.factor
    t = float(round(t)) if t >= 10.0 else round(t, 1)
    return min(t, max_ramp_s)


def decide(steps: list[Step], c: Criterion, max_ramp_s: float, check_points=()) -> Decision:
    """The next action of one speed's search from its steps so far (ascending ramps).

    The first pair of successive analysed steps that agrees (:func:`agrees`), whose
    longer step passes the gate (:func:`gate_problems`) and (``confirm_decay``) whose
    error model the pair before confirms (:func:`_measured_decay`) decides: its longer
    ramp is the speed's ramp (the error model bounds that one's error, not the shorter
    one's). A failed step is left out of the pairs. While a step is out, wait; when every step
    is in and none agreed, extend; at ``max_ramp_s``, give up on the longest ramp.

    ``check_points`` (:class:`CheckPoint`, steady-state points measured at this speed)
    anchor an agreeing pair: a floor and a plateau look alike to any comparison of ramps,
    not to a steady point. If the longer curve meets the criterion at the steady points
    (:func:`check_point_anchor`: max ``<= max_pct``, RMS ``<= rms_pct``) the pair decides,
    even the first pair or one the decay/shape check refused; if it misses them, the pair
    does not decide (a plateau). Without steady points inside the curve: as without them.
    """
    steps = sorted(steps, key=lambda s: s.ramp_s)
    done = [s for s in steps if s.status == "analysed"]
    points = tuple(check_points)
    n_unsteady = sum(1 for cp in points if not cp.steady)
    unsteady = f" ({n_unsteady} check point(s) never steady, not used)" if n_unsteady else ""
    last_reason = ""
    last_agreement = None
    prev: tuple[Agreement, Step, Step] | None = None
    for short, long in zip(done, done[1:]):
        f = long.ramp_s / short.ramp_s
        pair_c = Criterion(c.rms_pct, c.max_pct, f, c.max_hysteresis_rms_pct, c.min_dra_coverage)
        a = a_plain = curve_agreement(short.p_im_pa, short.eta_v_dra, long.p_im_pa, long.eta_v_dra, f)
        decay = None
        if c.confirm_decay and a is not None:
            exponent, decay = _measured_decay(prev, a, short, long, c)
            if exponent is not None:  # the error model with the measured (<= 1) exponent
                a = curve_agreement(short.p_im_pa, short.eta_v_dra, long.p_im_pa, long.eta_v_dra, f,
                                    min(exponent, 1.0))
        ok, why = agrees(a, pair_c)
        gate = gate_problems(long, c)
        text = a.describe(short.ramp_s, long.ramp_s) if a is not None else \
            f"DRA({short.ramp_s:g} s) vs DRA({long.ramp_s:g} s): {why}"
        if a is not None:
            prev = (a, short, long)
        est = long.estimate if long.estimate == short.estimate else f"{short.estimate}/{long.estimate}"
        hyst = "" if long.hysteresis_rms_pct is None else f"; hysteresis {long.hysteresis_rms_pct:.2f} %"
        crit = f"(criterion {c.rms_pct:g} % RMS / {c.max_pct:g} % max)"
        # steady check points replace the decay model's extrapolation: the pair needs only
        # to agree by the plain 1/T model (the weakest reading of D), the points say the rest
        anchor = check_point_anchor(long.p_im_pa, long.eta_v_dra, points) \
            if not gate and agrees(a_plain, pair_c)[0] else None
        if anchor is not None and anchor.worst_pct <= c.max_pct and anchor.rms_pct <= c.rms_pct:
            return Decision("decided", long.ramp_s, long.sweep_id,
                            f"{long.ramp_s:g} s: {a_plain.describe(short.ramp_s, long.ramp_s)} {crit}{hyst}; "
                            f"anchored by {anchor.n_points} check point(s): {anchor.describe()}{unsteady}; "
                            f"estimate {est}", a_plain)
        if anchor is not None:  # they agree, the steady points say both are wrong: a plateau
            ok, why, decay = False, "", (f"the two curves agree but miss the steady check points by "
                                         f"{anchor.worst_pct:.2f} % at {anchor.worst_p_pa / 1e3:.0f} kPa "
                                         f"(RMS {anchor.rms_pct:.2f} %): a plateau{unsteady}")
        if ok and not gate and decay is None:
            return Decision("decided", long.ramp_s, long.sweep_id,
                            f"{long.ramp_s:g} s: {text} {crit}{hyst}; estimate {est}{unsteady}", a)
        last_reason = f"{text}: " + "; ".join([w for w in [why] + gate + [decay] if w])
        last_agreement = a
    if any(s.status == "pending" for s in steps):
        out = [s for s in steps if s.status == "pending"]
        ref = done[-1].ramp_s if done else None
        vs = " vs ".join(f"{s.ramp_s:g} s" for s in ([done[-1]] if done else []) + out)
        return Decision("wait", reason=f"searching: {vs}" + ("" if ref is not None or len(out) > 1
                                                             else " (first sweep)"))
    if not steps:
        return Decision("wait", reason="no search sweep yet")
    longest = steps[-1]
    if longest.ramp_s >= max_ramp_s:
        best = done[-1] if done else None
        ramp = best.ramp_s if best is not None else max_ramp_s
        return Decision("gave_up", ramp, best.sweep_id if best is not None else None,
                        f"{ramp:g} s: no agreement up to max_ramp_s {max_ramp_s:g} s"
                        + (f" ({last_reason})" if last_reason else ""), last_agreement)
    return Decision("extend", next_ramp_s(longest.ramp_s, c, max_ramp_s),
                    reason=last_reason or f"{longest.sweep_id} failed; next ramp", agreement=last_agreement)


def decay_exponent(d_before_pct: float, short_before_s: float, long_before_s: float,
                   d_now_pct: float, short_now_s: float, long_now_s: float) -> float | None:
    """``a`` of ``e(T) = c T^-a`` from two successive differences (Richardson's idea).

    ``D(T1, T2) = c (T1^-a - T2^-a)``; the ratio of two such differences depends on ``a``
    alone and falls as ``a`` grows, so it is solved by bisection on [0, 3]. ``None``
    when the differences do not fall at all (no such ``a``)."""
    if not (d_before_pct > 0 and d_now_pct > 0):
        return None
    target = math.log(d_before_pct / d_now_pct)

    def log_ratio(a: float) -> float:
        before = short_before_s ** -a - long_before_s ** -a
        now = short_now_s ** -a - long_now_s ** -a
        return math.log(before / now)

    lo, hi = 1e-3, 3.0
    if target <= log_ratio(lo):
        return None
    if target >= log_ratio(hi):
        return hi
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if log_ratio(mid) < target else (lo, mid)
    return 0.5 * (lo + hi)


def _shape_correlation(before: Agreement, now: Agreement) -> float | None:
    """Correlation of two successive differences over p_im. If ``e(p, T) = c(p) T^-a``, each
    difference is ``c(p)`` times a constant: the same shape, correlation 1. ``None``: too
    few common points to tell."""
    import numpy as np

    pb, db = np.asarray(before.p_pa), np.asarray(before.d_pct)
    pn, dn = np.asarray(now.p_pa), np.asarray(now.d_pct)
    if pb.size < MIN_COMMON_POINTS or pn.size < MIN_COMMON_POINTS:
        return None
    keep = (pn >= pb.min()) & (pn <= pb.max())
    if keep.sum() < MIN_COMMON_POINTS:
        return None
    x, y = np.interp(pn[keep], pb, db), dn[keep]
    # about the origin, not the mean: a constant offset of both is the same shape too
    den = float(np.sqrt(np.sum(x * x) * np.sum(y * y)))
    return float(np.sum(x * y) / den) if den > 0 else None


def _measured_decay(prev, a: Agreement, short: Step, long: Step,
                    c: Criterion) -> tuple[float | None, str | None]:
    """(exponent, why not trusted) of a pair from the pair before it.

    The first pair is never trusted alone (two equally wrong curves look converged); a
    later one needs the measured exponent ``a >= MIN_DECAY_EXPONENT``, unless what is left
    of D is no larger than its noise (nothing systematic to extrapolate), and the two
    differences must have the same shape over p_im (:func:`_shape_correlation`). A pair
    that meets the criterion even with the slowest trusted decay needs neither: its
    difference is at the floor, where exponent and shape are set by noise."""
    if prev is None:
        return None, "first pair: the decay of the error is not measured yet (needs one more ramp)"
    pa, ps, pl = prev
    exponent = decay_exponent(pa.sys_rms_pct, ps.ramp_s, pl.ramp_s, a.sys_rms_pct, short.ramp_s, long.ramp_s)
    if a.sys_rms_pct <= a.noise_rms_pct:
        return exponent, None
    slow = curve_agreement(short.p_im_pa, short.eta_v_dra, long.p_im_pa, long.eta_v_dra,
                           long.ramp_s / short.ramp_s, MIN_DECAY_EXPONENT)
    if agrees(slow, c)[0]:
        return exponent, None
    # the shape is only seen where D stands clear of its noise (else noise sets the correlation)
    shape = _shape_correlation(pa, a) if a.sys_rms_pct > 2.0 * a.noise_rms_pct else None
    if shape is not None and shape < MIN_SHAPE_CORRELATION:
        return exponent, (f"the differences of the two pairs do not have the same shape (correlation "
                          f"{shape:.2f} < {MIN_SHAPE_CORRELATION:g}): the error is not a decaying T^-a "
                          "term here")
    if exponent is None or exponent < MIN_DECAY_EXPONENT:
        shown = "none" if exponent is None else f"T^-{exponent:.2f}"
        return exponent, (f"the difference fell from {pa.sys_rms_pct:.2f} % to {a.sys_rms_pct:.2f} % "
                          f"(error ~ {shown}, slower than T^-{MIN_DECAY_EXPONENT:g}): not converging like "
                          "the error model")
    return exponent, None


def first_sweeps_needed(c: Criterion, anchored: bool = False) -> int:
    """Search sweeps the earliest possible decision needs: two pairs (three sweeps) with
    ``confirm_decay``, unless steady check points can anchor the first pair, else one pair."""
    return 3 if c.confirm_decay and not anchored else 2


def cost_range_s(start_s: float, c: Criterion, max_ramp_s: float, sweep_overhead_s: float,
                 n_held: int, anchored: bool = False) -> tuple[float, float]:
    """(best, worst) cell time [s] of one auto speed: decided as soon as it can be (the
    second pair with ``confirm_decay``, else the first), or every
    ramp up to ``max_ramp_s`` tried and the held cam points run at ``max_ramp_s``.
    ``sweep_overhead_s``: holds, settle and move of one sweep; a sweep is 2 ramps + that.
    ``anchored``: the speed has steady check points (:func:`first_sweeps_needed`)."""
    ramps = [start_s]
    while ramps[-1] < max_ramp_s:
        ramps.append(next_ramp_s(ramps[-1], c, max_ramp_s))
    best_ramps = ramps[:first_sweeps_needed(c, anchored)]
    best = sum(2 * r + sweep_overhead_s for r in best_ramps) + n_held * (2 * best_ramps[-1] + sweep_overhead_s)
    worst = sum(2 * r + sweep_overhead_s for r in ramps) + n_held * (2 * ramps[-1] + sweep_overhead_s)
    return best, worst
