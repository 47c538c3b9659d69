"""The validation study: closed-loop dual-ramp sweeps on the simulated engine, scored
against the simulator's steady-state reference (the thesis's chapter 8 as one command).

A *case* is one sweep: (speed, ramp time, smoothing[, a different down-ramp time]).
Its outcome is the error table of :func:`sweeps.analysis.analyze_sweep`,
``errors[method][ramp] = {"rmse_pct", "mae_pct"}`` (method.md Sec. 5, (8.5)-(8.7)),
for the five estimates ``actual | observer | observer_tlc | observer_uie | maf`` on ``up | down | dra``
(``observer_tlc``: the observer with the thermal-lag correction of :mod:`sweeps.thermal_lag`).

The study is

* the **grid**: speeds x ramp times x smoothing factors;
* the **smoothing study**: smoothing 0, 0.2, 0.5 at one speed over the short ramps,
  where the corners of an unsmoothed target excite the gas dynamics (thesis 8.3.5);
* the **asymmetric case**: up- and down-ramp at different rates
  (``DualRampSweep.t_ramp_down_s``). The MAF-based estimate's filling error is
  proportional to the ramp rate, so with unequal rates the up- and down-ramp errors
  no longer cancel in the dual-ramp average; the observer removes the filling
  itself and holds (method.md 4.4, last point);
* **extensions**: at a speed where no tested ramp time passes for the observer, the
  ramp time is doubled (up to ``extend_max_s``) until one does, so the study says
  what that speed needs instead of "more than 120 s".

* **seeds**: with ``seeds = N`` every grid and extension case runs on N noise seeds
  (optionally each on its own perturbed engine, ``perturb``), and a ramp passes when
  the ``confidence`` share of them meets the measure of success
  (:mod:`cellctl.validation.spread`); the smoothing study and the asymmetric case run
  on the first seed.

Cases run in parallel in worker processes (one per core), or on a Dask cluster
(``scheduler``, :mod:`cellctl.validation.distributed`). Each worker builds its own
simulator; numba's on-disk cache (``cache=True``) shares the compiled code. The
per-case function is injectable (``case_fn``) so the aggregation and the
recommendation logic can be exercised on hand-made outcomes.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

METHODS: tuple[str, ...] = ("actual", "observer", "observer_tlc", "observer_uie", "maf")
RAMPS: tuple[str, ...] = ("up", "down", "dra")
KINDS: tuple[str, ...] = ("grid", "smoothing", "asymmetric", "extension")

DEFAULT_SPEEDS_RPM: tuple[float, ...] = (1000.0, 2000.0, 3000.0, 4500.0, 6000.0)
DEFAULT_RAMPS_S: tuple[float, ...] = (3.0, 10.0, 30.0, 60.0, 120.0)
DEFAULT_SMOOTHING: tuple[float, ...] = (0.2,)
#: smoothing factors of the smoothing study (thesis 8.3.5 used 0 .. 1 at 2000 rpm)
SMOOTHING_STUDY: tuple[float, ...] = (0.0, 0.2, 0.5)
SMOOTHING_STUDY_RAMPS_S: tuple[float, ...] = (3.0, 10.0, 30.0)
SMOOTHING_STUDY_SPEED_RPM = 2000.0
#: (up-ramp, down-ramp) times [s] of the asymmetric case, and its speed. The thesis's
#: 30 s / 10 s (its simulation) on the ideal engine; on the cell profile the same 3:1
#: asymmetry at the ramp the real engine needs (the 10 s down-ramp alone leaves ~4.5 %
#: of thermal lag at low p_im, for any estimate: no method passes at 30 s / 10 s there)
ASYMMETRIC_RAMPS_S: tuple[tuple[float, float], ...] = ((30.0, 10.0),)
ASYMMETRIC_RAMPS_BY_PROFILE_S: dict[str, tuple[tuple[float, float], ...]] = {
    "ideal": ASYMMETRIC_RAMPS_S, "cell": ((120.0, 40.0),)}
ASYMMETRIC_SPEED_RPM = 3000.0
#: holds of every sweep [s]; t_low = t_high = 10 s as in the thesis's case study (9.x)
T_LOW_S = 10.0
T_HIGH_S = 10.0


@dataclass(frozen=True)
class StudyCase:
    """One closed-loop dual-ramp sweep of the study.

    Attributes
    ----------
    speed_rpm : float
        Engine speed [rpm].
    ramp_s : float
        Up-ramp time [s] (also the down-ramp time unless ``ramp_down_s`` is set).
    smoothing : float
        Smoothing factor f of the target (6.8), 0 .. 1.
    ramp_down_s : float or None
        Down-ramp time [s] of an asymmetric sweep; ``None``: symmetric.
    kind : str
        Which part of the study the case belongs to (``KINDS``).
    engine_path : str or None
        Engine definition file; ``None``: the default engine.
    seed : int
        Sensor-noise seed of the simulator.
    profile : str
        Realism profile of the simulated engine (``"cell"`` or ``"ideal"``).
    perturb : float
        Half-width of the relative perturbation of the engine's parameters for this
        seed (``--perturb``, :mod:`cellctl.validation.perturb`); 0: the nominal engine.
    feedforward : str
        The controller's feed-forward (``cellctl.calibration.FEEDFORWARD_CHOICES``):
        ``learned`` from a first slow sweep (a real cell's), ``exact`` (the simulator's
        steady state) or ``none`` (PID alone).
    tune_volumes : bool
        Tune the observer volumes on the calibration sweep (thesis Sec. 6.3.2).
    """

    speed_rpm: float
    ramp_s: float
    smoothing: float
    ramp_down_s: float | None = None
    kind: str = "grid"
    engine_path: str | None = None
    seed: int = 0
    profile: str = "cell"
    perturb: float = 0.0
    feedforward: str = "learned"
    tune_volumes: bool = False

    @property
    def key(self) -> tuple:
        """What makes two cases the same sweep (the kind does not; the seed does)."""
        return (float(self.speed_rpm), float(self.ramp_s), float(self.smoothing),
                None if self.ramp_down_s is None else float(self.ramp_down_s), self.profile,
                int(self.seed), float(self.perturb))

    @property
    def sweep_s(self) -> float:
        """Scheduled sweep duration (9.3) [s]: 2 t_low + t_high + up-ramp + down-ramp."""
        down = self.ramp_s if self.ramp_down_s is None else self.ramp_down_s
        return 2.0 * T_LOW_S + T_HIGH_S + self.ramp_s + down

    def label(self) -> str:
        down = "" if self.ramp_down_s is None else f"/{self.ramp_down_s:g}"
        seed = f", seed {self.seed}" if self.seed or self.perturb else ""
        return f"{self.speed_rpm:g} rpm, {self.ramp_s:g}{down} s, f={self.smoothing:g}{seed}"


@dataclass
class CaseResult:
    """The outcome of one case.

    Attributes
    ----------
    case : StudyCase
    errors : dict
        ``errors[method][ramp] = {"rmse_pct": x, "mae_pct": y}`` against the
        steady-state reference; methods and ramps as in ``METHODS``, ``RAMPS``.
    wall_s : float
        Wall-clock time of the case in its worker [s].
    simulated_s : float
        Simulated time of the case [s].
    extra : dict
        Anything else worth reporting (tracking figures of the controller).
    failure : str or None
        One-line reason when the case could not be run or analysed.
    """

    case: StudyCase
    errors: dict[str, dict[str, dict[str, float]]] = field(default_factory=dict)
    wall_s: float = float("nan")
    simulated_s: float = float("nan")
    extra: dict[str, Any] = field(default_factory=dict)
    failure: str | None = None

    def to_dict(self) -> dict:
        """JSON (one line of ``cases.jsonl``); :meth:`from_dict` inverts it."""
        return {"case": asdict(self.case), "errors": self.errors, "wall_s": _num(self.wall_s),
                "simulated_s": _num(self.simulated_s), "extra": self.extra, "failure": self.failure}

    @classmethod
    def from_dict(cls, d: dict) -> "CaseResult":
        nan = float("nan")
        return cls(StudyCase(**d["case"]), errors=d.get("errors") or {},
                   wall_s=nan if d.get("wall_s") is None else d["wall_s"],
                   simulated_s=nan if d.get("simulated_s") is None else d["simulated_s"],
                   extra=d.get("extra") or {}, failure=d.get("failure"))

    def error(self, method: str, ramp: str, measure: str) -> float:
        """One figure, NaN when absent."""
        try:
            v = self.errors[method][ramp][measure]
        except KeyError:
            return float("nan")
        return float("nan") if v is None else float(v)


CaseFn = Callable[[StudyCase], CaseResult]

from cellctl.validation.parallel import default_workers, run_cases  # noqa: E402  (uses the types above)
from cellctl.validation.spread import summary_rows  # noqa: E402

_run_cases = run_cases


# --------------------------------------------------------------------------- planning
def plan_cases(
    speeds_rpm: Sequence[float] = DEFAULT_SPEEDS_RPM,
    ramps_s: Sequence[float] = DEFAULT_RAMPS_S,
    smoothings: Sequence[float] = DEFAULT_SMOOTHING,
    *,
    engine_path: str | None = None,
    smoothing_study: bool = True,
    asymmetric: bool = True,
    seed: int = 0,
    profile: str = "cell",
    perturb: float = 0.0,
    feedforward: str = "learned",
    tune_volumes: bool = False,
) -> list[StudyCase]:
    """The cases of the study, without duplicates, grid first.

    The smoothing study runs at ``SMOOTHING_STUDY_SPEED_RPM`` if that speed is in the
    grid, else at the grid speed closest to it, over the grid's ramps that are at
    most 30 s (the short ramps, where smoothing matters). The asymmetric case runs at
    the grid speed closest to ``ASYMMETRIC_SPEED_RPM``, and its symmetric twin
    (same speed, the up-ramp time, first smoothing) is added when the grid lacks it.
    """
    if not speeds_rpm or not ramps_s or not smoothings:
        raise ValueError("the study needs at least one speed, one ramp time and one smoothing")
    cases: dict[tuple, StudyCase] = {}

    def add(c: StudyCase) -> None:
        cases.setdefault(c.key, c)

    common = dict(engine_path=engine_path, seed=seed, profile=profile, perturb=perturb,
                  feedforward=feedforward, tune_volumes=tune_volumes)
    for n in speeds_rpm:
        for f in smoothings:
            for r in ramps_s:
                add(StudyCase(float(n), float(r), float(f), kind="grid", **common))
    if smoothing_study:
        n = _closest(speeds_rpm, SMOOTHING_STUDY_SPEED_RPM)
        short = [r for r in ramps_s if r <= 30.0] or [min(ramps_s)]
        for f in SMOOTHING_STUDY:
            for r in short:
                add(StudyCase(n, float(r), f, kind="smoothing", **common))
    if asymmetric:
        n = _closest(speeds_rpm, ASYMMETRIC_SPEED_RPM)
        f = float(smoothings[0])
        for up, down in ASYMMETRIC_RAMPS_BY_PROFILE_S.get(profile, ASYMMETRIC_RAMPS_S):
            add(StudyCase(n, up, f, ramp_down_s=down, kind="asymmetric", **common))
            add(StudyCase(n, up, f, kind="grid", **common))
    return list(cases.values())


def _closest(values: Iterable[float], target: float) -> float:
    return float(min(values, key=lambda v: (abs(float(v) - target), float(v))))


# --------------------------------------------------------------------------- rows
def rows_from(results: Iterable[CaseResult]) -> list[dict]:
    """The study's JSON rows: one per (case, method, ramp) that has a figure.

    Keys: ``speed_rpm, ramp_s, smoothing, method, ramp, rmse_pct, mae_pct``, plus
    ``ramp_down_s`` (``None`` for a symmetric sweep), ``kind``, ``seed`` and
    ``reference_coverage`` (share of the swept grid the reference covers, ``None`` if not
    recorded).
    """
    rows = []
    for res in results:
        c = res.case
        for method in METHODS:
            for ramp in RAMPS:
                e = res.errors.get(method, {}).get(ramp)
                if e is None:
                    continue
                rows.append({
                    "speed_rpm": c.speed_rpm,
                    "ramp_s": c.ramp_s,
                    "smoothing": c.smoothing,
                    "method": method,
                    "ramp": ramp,
                    "rmse_pct": _num(e.get("rmse_pct")),
                    "mae_pct": _num(e.get("mae_pct")),
                    "ramp_down_s": c.ramp_down_s,
                    "kind": c.kind,
                    "seed": c.seed,
                    # share of the swept grid the steady-state reference covers (no pass below 1)
                    "reference_coverage": _num(res.extra.get("reference_coverage")),
                })
    return rows


def _num(x: Any) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if x == x and abs(x) != float("inf") else None


# --------------------------------------------------------------------------- the study
@dataclass
class StudyConfig:
    """What ``cellctl validate`` runs. Defaults: the thesis-sized study."""

    speeds_rpm: tuple[float, ...] = DEFAULT_SPEEDS_RPM
    ramps_s: tuple[float, ...] = DEFAULT_RAMPS_S
    smoothings: tuple[float, ...] = DEFAULT_SMOOTHING
    engine_path: str | None = None
    smoothing_study: bool = True
    asymmetric: bool = True
    #: longest ramp time [s] tried by the extension rounds; 0 disables them
    extend_max_s: float = 480.0
    workers: int | None = None
    seed: int = 0
    #: realism profile of the simulated engine: "cell" (what a real cell adds) or "ideal"
    profile: str = "cell"
    #: noise seeds per grid case: seed, seed + 1, ..., seed + seeds - 1 (``--seeds``)
    seeds: int = 1
    #: share of the seeds that must meet the measure of success (``--confidence``)
    confidence: float = 0.95
    #: half-width of the per-seed relative perturbation of engine parameters (``--perturb``)
    perturb: float = 0.0
    #: Dask scheduler address (``--scheduler``); None: worker processes on this machine
    scheduler: str | None = None
    #: feed-forward of every sweep (``StudyCase.feedforward``)
    feedforward: str = "learned"
    #: tune the observer volumes on the calibration sweep (``StudyCase.tune_volumes``)
    tune_volumes: bool = False

    @property
    def seed_list(self) -> list[int]:
        """The noise seeds of every grid case; the extras run on the first only."""
        return list(range(int(self.seed), int(self.seed) + max(1, int(self.seeds))))

    def recommend_smoothing(self) -> float:
        """The smoothing whose grid the recommendation uses: 0.2 if run, else the first."""
        return 0.2 if 0.2 in self.smoothings else float(self.smoothings[0])


@dataclass
class StudyReport:
    config: StudyConfig
    results: list[CaseResult]
    wall_s: float
    engine_name: str = ""
    workers: int = 1
    #: speed -> why the extension rounds stopped without a passing ramp
    extension_stopped: dict[float, str] = field(default_factory=dict)

    @property
    def rows(self) -> list[dict]:
        return rows_from(self.results)

    @property
    def failures(self) -> list[CaseResult]:
        return [r for r in self.results if r.failure]

    def to_dict(self) -> dict:
        from cellctl.validation.recommend import recommend, recommendations_to_dict

        recs = recommend(self.rows, smoothing=self.config.recommend_smoothing(),
                         methods=("observer", "observer_tlc", "maf"),
                         confidence=self.config.confidence, seeds=self.config.seeds)
        cfg = asdict(self.config)
        return {
            "engine": self.engine_name,
            "config": cfg,
            "rows": self.rows,
            "summary": summary_rows(self.rows, self.config.seeds),
            "recommended": recommendations_to_dict(recs),
            "asymmetric": asymmetric_summary(self.results),
            "cases": [{k: v for k, v in r.to_dict().items() if k != "errors"} for r in self.results],
            "extension_stopped": {f"{k:g}": v for k, v in self.extension_stopped.items()},
            "wall_s": self.wall_s,
            "workers": self.workers,
        }


def run_study(
    config: StudyConfig,
    case_fn: CaseFn | None = None,
    *,
    on_planned: Callable[[int], None] | None = None,
    on_done: Callable[[CaseResult], None] | None = None,
    previous: Iterable[CaseResult] = (),
) -> StudyReport:
    """Plan and run the study, then the extension rounds for speeds still unresolved.

    ``on_planned(n)`` is told how many more cases are about to run (once for the
    grid, once per extension round), ``on_done`` about every case newly finished.
    ``previous``: results of an interrupted run of the same study (``--resume``);
    a planned case found there without a failure is taken from it, not run again.
    With ``config.scheduler`` the cases run on that Dask cluster.
    """
    if config.scheduler:
        from cellctl.validation.distributed import dask_client

        with dask_client(config.scheduler) as client:
            return _run_study(config, case_fn, on_planned, on_done, previous, client)
    return _run_study(config, case_fn, on_planned, on_done, previous, None)


def _run_study(config, case_fn, on_planned, on_done, previous, client) -> StudyReport:
    from cellctl.validation.recommend import recommend

    t0 = time.perf_counter()
    seeds = config.seed_list
    workers = default_workers() if config.workers is None else max(1, config.workers)
    if client is not None:
        from cellctl.validation.distributed import worker_count

        workers = worker_count(client)
    # a logged case run with another feed-forward or volume setting is another case
    done = {r.case.key: r for r in previous if not r.failure and r.case.feedforward == config.feedforward
            and bool(r.case.tune_volumes) == bool(config.tune_volumes)}

    def run_cases(cases, case_fn, workers, on_done):  # noqa: F811 - reuse, then run the rest
        todo = [c for c in cases if c.key not in done]
        fresh = iter(_run_cases(todo, case_fn, workers=workers, on_done=on_done, client=client))
        return [replace(done[c.key], case=c) if c.key in done else next(fresh) for c in cases]

    cases = [c for s in seeds for c in plan_cases(
        config.speeds_rpm, config.ramps_s, config.smoothings, engine_path=config.engine_path,
        smoothing_study=config.smoothing_study and s == seeds[0],
        asymmetric=config.asymmetric and s == seeds[0], seed=s, profile=config.profile,
        perturb=config.perturb, feedforward=config.feedforward, tune_volumes=config.tune_volumes)]
    if on_planned:
        on_planned(sum(c.key not in done for c in cases))
    results = run_cases(cases, case_fn, workers=workers, on_done=on_done)
    f = config.recommend_smoothing()
    ramp = max(config.ramps_s)
    stopped: dict[float, str] = {}
    while config.extend_max_s and ramp * 2.0 <= config.extend_max_s:
        recs = recommend(rows_from(results), smoothing=f, methods=("observer",),
                         confidence=config.confidence, seeds=config.seeds)
        unresolved = [float(n) for n in config.speeds_rpm
                      if recs.get(float(n), {}).get("observer") is None
                      or recs[float(n)]["observer"].ramp_s is None]
        for n in unresolved:
            why = _not_worth_extending(results, n, f, ramp, len(seeds), config.confidence)
            if why and n not in stopped:
                stopped[n] = why
        unresolved = [n for n in unresolved if n not in stopped]
        if not unresolved:
            break
        ramp *= 2.0
        more = [StudyCase(n, ramp, f, kind="extension", engine_path=config.engine_path,
                          seed=s, profile=config.profile, perturb=config.perturb,
                          feedforward=config.feedforward, tune_volumes=config.tune_volumes)
                for n in unresolved for s in seeds]
        if on_planned:
            on_planned(sum(c.key not in done for c in more))
        results += run_cases(more, case_fn, workers=workers, on_done=on_done)
    return StudyReport(config, results, time.perf_counter() - t0,
                       engine_name=_engine_name(config.engine_path), workers=workers,
                       extension_stopped=stopped)


#: an extension round must cut the observer's DRA error score by at least this factor,
#: else the error is not the dynamic kind a longer ramp removes and doubling stops
EXTENSION_MIN_GAIN = 0.8


def _score(res: CaseResult) -> float:
    """max(RMSE / 1 %, MAE / 2 %) of the observer's DRA: < 1 meets the measure of success."""
    return max(res.error("observer", "dra", "rmse_pct") / 1.0, res.error("observer", "dra", "mae_pct") / 2.0)


def _not_worth_extending(results: list[CaseResult], speed_rpm: float, smoothing: float,
                         longest_s: float, n_seeds: int = 1, confidence: float = 0.95) -> str:
    """Why doubling the ramp at this speed is pointless ("" if it is worth a try).

    Per ramp time, the score compared is the one the seeds meet with ``confidence``
    (:func:`cellctl.validation.spread.confidence_score`): the recommendation's criterion.
    """
    from collections import defaultdict

    from cellctl.validation.spread import confidence_score

    per_ramp: dict[float, list[float]] = defaultdict(list)
    for r in results:
        if (r.case.speed_rpm == speed_rpm and r.case.ramp_down_s is None
                and abs(r.case.smoothing - smoothing) < 1e-9 and r.case.kind in ("grid", "extension")):
            per_ramp[float(r.case.ramp_s)].append(float("inf") if r.failure or not r.errors else _score(r))
    ok = sorted((ramp, confidence_score(sc, n_seeds, confidence)) for ramp, sc in per_ramp.items())
    ok = [(ramp, sc) for ramp, sc in ok if sc < float("inf")]
    in_seeds = " in too many seeds" if n_seeds > 1 else ""
    if not ok:
        return f"every sweep at this speed failed{in_seeds}"
    if ok[-1][0] < longest_s:
        return f"the {longest_s:g} s sweep failed{in_seeds}"
    if len(ok) >= 2 and ok[-1][1] > EXTENSION_MIN_GAIN * ok[-2][1]:
        return (f"the observer's error barely falls from {ok[-2][0]:g} s to {ok[-1][0]:g} s ramps "
                f"(score {ok[-2][1]:.2f} -> {ok[-1][1]:.2f}): a steady error, not a dynamic one")
    return ""


def _engine_name(engine_path: str | None) -> str:
    try:
        from simulator import load_engine

        return str(load_engine(engine_path).name)
    except Exception:  # the name is cosmetic; a bad file is reported by the cases
        return os.path.basename(engine_path) if engine_path else "default"


def asymmetric_summary(results: Sequence[CaseResult]) -> list[dict]:
    """Each asymmetric case beside its symmetric twin: DRA errors of observer and MAF.

    ``degradation`` is asymmetric / symmetric DRA MAE per method (> 1: worse).
    """
    by_key = {r.case.key: r for r in results}
    out = []
    for r in results:
        c = r.case
        if c.ramp_down_s is None or r.failure:
            continue
        twin = by_key.get(replace(c, ramp_down_s=None).key)
        entry: dict[str, Any] = {"speed_rpm": c.speed_rpm, "ramp_up_s": c.ramp_s,
                                 "ramp_down_s": c.ramp_down_s, "smoothing": c.smoothing}
        for method in ("observer", "maf"):
            asym = {m: _num(r.error(method, "dra", m)) for m in ("rmse_pct", "mae_pct")}
            sym = ({m: _num(twin.error(method, "dra", m)) for m in ("rmse_pct", "mae_pct")}
                   if twin is not None and not twin.failure else None)
            ratio = None
            if sym and sym["mae_pct"] and asym["mae_pct"] is not None:
                ratio = asym["mae_pct"] / sym["mae_pct"]
            entry[method] = {"asymmetric": asym, "symmetric": sym, "degradation": ratio}
        out.append(entry)
    return out


# --------------------------------------------------------------------------- the real case
def simulate_case(case: StudyCase) -> CaseResult:
    """One closed-loop sweep on the simulated engine, analysed against steady state.

    Runs in a worker process: builds its own engine and simulator, drives the sweep
    through :func:`cellctl.sweep_runner.run_sweep` with the closed-loop controller on
    the SimAdapter (pace: as fast as possible), analyses the recording with
    :func:`sweeps.analysis.analyze_sweep`, and scores it against
    :func:`simulator.steady_curve` at the same speed, cams and throttle reserve.
    """
    from cellctl.validation._case import run_simulated_case

    return run_simulated_case(case)
