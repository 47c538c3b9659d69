"""The simulated engine as the reference of an analysis: its steady state.

When a recording came from the simulated engine (metadata ``producer`` names the
simulator), the simulator's own steady-state eta_v curve at the recording's speed and
cams is the reference the eta_v errors (8.5)-(8.7) are scored against, as in the
thesis's simulation study (Sec. 8.1.1). It scores the analysis and never feeds it: the
thermocouple lag and the volumes come from the cell's calibration
(:mod:`sweeps.calibration`, ``cellctl calibrate``), not from the simulator's sensor model.
Heavy imports stay inside the functions so ``cellctl --help`` is fast.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional


def recording_engine(meta: dict, engine_path: Optional[Path] = None, mismatch_ok: bool = False):
    """The engine definition a recording was made on (issue 13, item 3).

    * the recording carries its engine file (metadata ``engine_toml``): that, unless
      ``engine_path`` is given;
    * ``engine_path`` given: that file; if its hash is not the recorded
      ``engine_file_sha256``, a :class:`UserError` unless ``mismatch_ok``;
    * neither (an older recording): the shipped engine, under the same hash check.

    Returns ``(EngineDefinition, note)``; ``note`` says which engine is used when it is
    not the recording's own (``mismatch_ok``).
    """
    import tempfile

    from cellctl.errors import UserError
    from simulator import load_engine

    recorded = meta.get("engine_file_sha256")
    name = meta.get("engine_name") or "?"
    text = meta.get("engine_toml")
    if engine_path is None and isinstance(text, str) and text:
        with tempfile.TemporaryDirectory(prefix="cellctl-engine-") as tmp:
            path = Path(tmp) / f"{name if name.isidentifier() else 'engine'}.toml"
            path.write_text(text, encoding="utf-8")
            return load_engine(path), ""
    eng = load_engine(engine_path)
    if not recorded or recorded == eng.sha256:
        return eng, ""
    which = f"--engine {engine_path}" if engine_path is not None else f"the shipped engine {eng.name!r}"
    what = (f"{which} is not the engine the recording was made on ({name!r}, sha256 "
            f"{recorded[:12]}..., this file {eng.sha256[:12]}...)")
    if mismatch_ok:
        return eng, f"{what}; scored against it as asked (--engine-mismatch-ok)"
    hint = ("drop --engine to use the definition the recording carries, or " if text else
            "pass --engine with the engine file it was made on, or ")
    raise UserError(f"{what}: {hint}--engine-mismatch-ok to score against it anyway")


def simulator_reference(meta: dict, speed_rpm: float, ivo_deg: float, evc_deg: float, p_im_pa,
                        engine_path=None):
    """The simulator's steady-state eta_v at the recording's operating point, or ``None``.

    ``engine_path``: an engine file, an ``EngineDefinition`` (e.g. from
    :func:`recording_engine`) or ``None`` (the shipped engine).
    Returns ``(ReferenceCurve, note)``; ``note`` says why there is no reference or
    warns when the engine file's hash differs from the one recorded.
    """
    import numpy as np

    from simulator import load_engine, steady_curve
    from sweeps.analysis import ReferenceCurve

    eng = engine_path if hasattr(engine_path, "limits") else load_engine(engine_path)
    # the reference is the engine the recording was made on: same file, same realism
    eng = eng.with_profile(meta.get("simulator_profile") or "ideal")
    note = ""
    recorded = meta.get("engine_file_sha256")
    current = getattr(eng, "file_sha256", None) or getattr(eng, "sha256", None)
    if recorded and current and recorded != current:
        note = "engine file differs from the one recorded (hash mismatch); reference may not match"
    sweep = meta.get("sweep") or {}
    kw = {}
    if sweep.get("dp_th_pa") is not None:
        kw["dp_th_pa"] = float(sweep["dp_th_pa"])
    p = np.asarray(p_im_pa, dtype=float)
    cams = {k: None if v is None else float(v) for k, v in (("ivo_deg", ivo_deg), ("evc_deg", evc_deg))}
    curve = steady_curve(eng, float(speed_rpm), p, **cams, **kw)  # None: the engine's own cams
    eta_v = curve["eta_v"].to_numpy(dtype=float)
    ok = np.isfinite(eta_v)
    if "reached" in curve.columns:  # a target the engine cannot hold is not a reference point
        ok &= curve["reached"].to_numpy(dtype=bool)
    if ok.sum() < 2:
        return None, "simulator steady state failed on the sweep's p_im range"
    # unreached points stay in as NaN: the grid points next to them are then not covered
    # (ReferenceCurve.at), so the scoring sees the gap instead of interpolating over it
    ref = ReferenceCurve(p, np.where(ok, eta_v, np.nan), f"steady state ({eng.name}, simulator)")
    if not ok.all():
        missed = p[~ok]
        gap = (f"the engine does not settle at {int((~ok).sum())} of {ok.size} p_im points "
               f"({missed.min() / 1e3:.0f}-{missed.max() / 1e3:.0f} kPa): reference covers "
               f"{100 * ref.coverage_of(p):.0f} % of the sweep, no pass")
        note = f"{note}; {gap}" if note else gap
    return ref, note


_CURVES: dict[tuple, dict | None] = {}


def reference_curve(engine, profile: str | None, sweep, n_points: int = 41) -> dict | None:
    """The simulator's steady-state eta_v over a sweep's p_im range, as the JSON the live
    documents carry (``SweepStart.reference``): ``{"p_im_pa": [...], "eta_v": [...]}``
    with None where the engine does not settle; None if it settles nowhere. Cached per
    operating point (a re-run or a quality re-run costs nothing).

    Parameters
    ----------
    engine : EngineDefinition of the simulated cell.
    profile : the simulator profile the cell runs (the campaign's ``engine.profile``).
    sweep : DualRampSweep (speed, cams, throttle reserve, p_im range).
    n_points : points of the curve.
    """
    import numpy as np

    key = (id(engine), profile, sweep.speed_rpm, sweep.ivo_deg, sweep.evc_deg, sweep.dp_th_pa,
           sweep.p_min_pa, sweep.p_max_pa, n_points)
    if key not in _CURVES:
        p = np.linspace(sweep.p_min_pa, sweep.p_max_pa, n_points)
        meta = {"simulator_profile": profile, "sweep": {"dp_th_pa": sweep.dp_th_pa}}
        try:
            ref, _ = simulator_reference(meta, sweep.speed_rpm, sweep.ivo_deg, sweep.evc_deg, p,
                                         engine_path=engine)
        except Exception:  # noqa: BLE001 - a missing reference must never cost the sweep
            ref = None
        _CURVES[key] = None if ref is None else {
            "p_im_pa": [float(x) for x in ref.p_im_pa],
            "eta_v": [float(x) if np.isfinite(x) else None for x in ref.eta_v]}
    return _CURVES[key]
