"""Read a recorded sweep, from memory or from an MDF4 file, and check it can be analysed.

Layout (docs/architecture.md, "MDF4 layout"): asammdf MDF 4.10, one channel group,
master channel = time [s], one signal per schema channel, metadata as
``json.dumps(metadata)`` in the header comment (read back wrapped in
``<HDcomment><TX>..</TX></HDcomment>``). In memory: a DataFrame with a ``time_s``
column and ``df.attrs["metadata"]``.

Every user mistake becomes :class:`sweeps.errors.RecordingError` with one line
naming the file or the channel.
"""

from __future__ import annotations

import gc
import json
import logging
import os
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd

from sweeps import schema
from sweeps.errors import RecordingError


def parse_metadata_comment(comment: str | None) -> dict:
    """Metadata dict from an MDF header comment: plain JSON or ``<HDcomment><TX>json</TX>``."""
    if not comment:
        return {}
    text = comment.strip()
    if text.startswith("<"):
        try:
            tx = ET.fromstring(text).find(".//TX")
        except ET.ParseError as exc:
            raise RecordingError(f"recording metadata: header comment is not valid XML ({exc})") from None
        text = (tx.text or "").strip() if tx is not None else ""
    if not text:
        return {}
    try:
        meta = json.loads(text)
    except json.JSONDecodeError:
        return {"comment": text}  # a foreign MDF with a free-text comment: keep it, no metadata
    return meta if isinstance(meta, dict) else {"comment": meta}


#: units a cell may record a schema channel in, per schema unit: spelling (matched
#: without case or spaces) -> (scale, offset) so that value_in_schema_unit = value * scale + offset. Only
#: conversions that are certain; anything else is refused with the accepted list.
_UNIT_CONVERSIONS: dict[str, dict[str, tuple[float, float]]] = {
    "Pa": {"Pa": (1.0, 0.0), "hPa": (1e2, 0.0), "mbar": (1e2, 0.0), "kPa": (1e3, 0.0),
           "bar": (1e5, 0.0), "psi": (6894.757293168, 0.0)},  # no MPa: case-blind, it is mPa
    "K": {"K": (1.0, 0.0), "degC": (1.0, 273.15), "°C": (1.0, 273.15), "C": (1.0, 273.15),
          "celsius": (1.0, 273.15)},
    "kg/s": {"kg/s": (1.0, 0.0), "g/s": (1e-3, 0.0), "kg/min": (1.0 / 60.0, 0.0),
             "kg/h": (1.0 / 3600.0, 0.0), "g/min": (1e-3 / 60.0, 0.0)},
    "rpm": {"rpm": (1.0, 0.0), "1/min": (1.0, 0.0), "min-1": (1.0, 0.0), "min^-1": (1.0, 0.0),
            "r/min": (1.0, 0.0), "rev/min": (1.0, 0.0), "U/min": (1.0, 0.0),
            "rev/s": (60.0, 0.0), "rps": (60.0, 0.0), "rad/s": (30.0 / np.pi, 0.0)},
    "degCA": {"degCA": (1.0, 0.0), "deg": (1.0, 0.0), "°": (1.0, 0.0), "°CA": (1.0, 0.0),
              "degCrk": (1.0, 0.0), "°Crk": (1.0, 0.0), "°KW": (1.0, 0.0)},
    "deg": {"deg": (1.0, 0.0), "°": (1.0, 0.0)},
    "1": {"1": (1.0, 0.0), "-": (1.0, 0.0), "%": (1e-2, 0.0)},
    "s": {"s": (1.0, 0.0), "ms": (1e-3, 0.0), "us": (1e-6, 0.0), "µs": (1e-6, 0.0)},
    "kg": {"kg": (1.0, 0.0), "g": (1e-3, 0.0)},
}


#: channels the analysis reads: a unit with no certain conversion refuses the recording;
#: any other schema channel in such a unit (a throttle in %) is left out with a note
_ANALYSED = frozenset((schema.TIME, *schema.REQUIRED, "t_c_out_k", *schema.TRUTH))


def _normalised_unit(unit: str) -> str:
    return "".join(str(unit).split()).lower().replace("deg.", "deg")


def to_schema_unit(name: str, values: np.ndarray, unit: str | None, source: str) -> tuple[np.ndarray, str]:
    """``values`` of schema channel ``name`` recorded in ``unit``, in the schema's unit.

    Parameters
    ----------
    name : str
        A schema channel or ``time_s``; other channels are returned unchanged.
    values : numpy.ndarray
        The samples as recorded.
    unit : str or None
        The unit the file states for the channel; empty or None: the schema's unit.
    source : str
        Named in the error.

    Returns
    -------
    (numpy.ndarray, str)
        The samples in the schema unit, and the unit converted from ("" when none was).

    Raises
    ------
    RecordingError
        A unit that is not the schema's and has no certain conversion to it.
    """
    if name != schema.TIME and name not in schema.CHANNELS:
        return values, ""
    want = schema.unit_of(name)
    key = _normalised_unit(unit or "")
    if not key or key == _normalised_unit(want):
        return values, ""
    table = _UNIT_CONVERSIONS.get(want, {})
    lookup = {_normalised_unit(u): factors for u, factors in table.items()}
    if key not in lookup:
        accepted = ", ".join(dict.fromkeys([want, *table]))
        raise RecordingError(f"{source}: channel {name!r} is recorded in {unit!r}; expected {want} "
                             f"(accepted: {accepted})")
    scale, offset = lookup[key]
    if scale == 1.0 and offset == 0.0:
        return values, ""
    return values * scale + offset, str(unit)


def _open_mdf(mdf_class, path: Path):
    """``(MDF, None)`` or ``(None, exception type name)`` for a file asammdf cannot open.

    A truncated file leaves asammdf a half-built object whose ``__del__`` fails; Python
    prints that as "Exception ignored in ..." with a traceback after our one-line error.
    It is asammdf's clean-up of a file we already reject, so it is silenced here.
    """
    hook = sys.unraisablehook
    sys.unraisablehook = lambda _unraisable: None
    try:
        try:
            return mdf_class(str(path)), None
        except Exception as exc:  # asammdf raises many types for a non-MDF file
            failure = type(exc).__name__
        gc.collect()  # run the half-built object's __del__ while the hook is silenced
        return None, failure
    finally:
        sys.unraisablehook = hook


def _refuse_non_mdf(path: Path) -> None:
    """Say what a file is when it is not MDF at all (an MDF file starts with ``MDF``):
    an empty file, a CSV export, ... rather than asammdf's exception name."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(64)
    except OSError as exc:
        raise RecordingError(f"recording {path}: cannot read it ({exc.strerror})") from None
    if head.startswith(b"MDF") or head.startswith(b"UnFinMF"):
        return
    if not head:
        raise RecordingError(f"not a readable MDF4 recording: {path} is an empty file (0 bytes)")
    text = head.decode("utf-8", "replace")
    if all(c.isprintable() or c in "\r\n\t" for c in text):
        first = text.splitlines()[0][:40] if text.splitlines() else ""
        raise RecordingError(f"not a readable MDF4 recording: {path} is a text file (starts {first!r}); "
                             "cellctl reads MDF4 (.mf4), as `cellctl sweep` or an MDF-writing logger writes it")
    raise RecordingError(f"not a readable MDF4 recording: {path} (no MDF identification block)")


def _read_mdf(path: Path) -> tuple[pd.DataFrame, dict]:
    if not path.exists():
        raise RecordingError(f"recording not found: {path}")
    if path.is_dir():
        raise RecordingError(f"recording is a directory, not an MDF4 file: {path}")
    if not path.is_file():  # a FIFO or a device: reading it would block or never end
        raise RecordingError(f"recording is not a regular file (a pipe or a device?): {path}")
    _refuse_non_mdf(path)
    from asammdf import MDF  # heavy import, only for files

    log = logging.getLogger("asammdf")  # it logs an unparsable header comment; we say it ourselves
    level = log.level
    log.setLevel(logging.CRITICAL)
    try:
        return _read_open_mdf(MDF, path)
    finally:
        log.setLevel(level)


def _read_open_mdf(mdf_class, path: Path) -> tuple[pd.DataFrame, dict]:
    mdf, failure = _open_mdf(mdf_class, path)
    if mdf is None:
        raise RecordingError(f"not a readable MDF4 recording: {path} ({failure})")
    try:
        meta = parse_metadata_comment(mdf.header.comment)
        wanted: list[tuple[str, int, int]] = []
        seen: set[str] = set()
        time_unit = ""
        for gi, group in enumerate(mdf.groups):
            master = mdf.masters_db.get(gi)
            for ci, ch in enumerate(group.channels):
                if ci == master and not time_unit:
                    time_unit = getattr(ch, "unit", "") or ""
                if ci != master and ch.name not in seen and ch.name != schema.TIME:
                    seen.add(ch.name)
                    wanted.append((ch.name, gi, ci))
        if not wanted:
            raise RecordingError(f"recording {path} has no channels")
        signals = mdf.select([(None, gi, ci) for _, gi, ci in wanted])  # one pass: much faster than get()
        raster = _raster_of(wanted, signals)
        time = np.asarray(raster, dtype=float)
        converted: dict[str, str] = {}
        resampled: dict[str, str] = {}
        dropped: dict[str, str] = {}
        columns: dict[str, np.ndarray] = {}
        for (name, _, _), sig in zip(wanted, signals):
            try:
                values = np.asarray(sig.samples, dtype=float)
            except (TypeError, ValueError):
                if name in schema.CHANNELS:
                    raise RecordingError(f"recording {path}: channel {name!r} is not numeric "
                                         f"({sig.samples.dtype}); expected {schema.unit_of(name)}") from None
                continue  # a foreign text / byte channel the analysis never reads
            if values.ndim != 1:
                if name in schema.CHANNELS:
                    raise RecordingError(f"recording {path}: channel {name!r} has {values.ndim}-D samples; "
                                         "expected one value per time stamp")
                continue
            stamps = np.asarray(sig.timestamps, dtype=float)
            if stamps.shape != time.shape or not np.array_equal(stamps, time, equal_nan=True):
                values, resampled[name] = _onto_raster(name, stamps, values, time, str(path))
            try:
                columns[name], converted[name] = to_schema_unit(name, values, sig.unit, str(path))
            except RecordingError:
                if name in _ANALYSED:
                    raise
                columns.pop(name, None)  # a channel the analysis never reads: left out, and said so
                dropped[name] = f"recorded in {sig.unit!r}, expected {schema.unit_of(name)}"
        time, converted[schema.TIME] = to_schema_unit(schema.TIME, time, time_unit, str(path))
    finally:
        mdf.close()
    df = pd.DataFrame({schema.TIME: time, **columns})
    converted = {k: v for k, v in converted.items() if v}
    if converted:  # said to the user (cellctl analyze's note), never silent
        meta = {**meta, "units_converted": {k: f"{v} -> {schema.unit_of(k)}" for k, v in converted.items()}}
    if resampled:
        meta = {**meta, "channels_resampled": resampled}
    if dropped:
        meta = {**meta, "channels_dropped": dropped}
    df.attrs["metadata"] = meta
    return df, meta


def _raster_of(wanted, signals) -> np.ndarray:
    """The time base of a recording: that of ``p_im_pa`` (the sweep's own signal), else
    the raster with the most samples. Channels logged at other rates are put onto it."""
    for (name, _, _), sig in zip(wanted, signals):
        if name == "p_im_pa":
            return sig.timestamps
    return max((sig.timestamps for sig in signals), key=len)


def _onto_raster(name: str, stamps: np.ndarray, values: np.ndarray, time: np.ndarray,
                 source: str) -> tuple[np.ndarray, str]:
    """A channel logged on another raster (a slow group of a multi-rate logger),
    linearly interpolated onto the recording's time base; refused when it does not
    cover that time base (no extrapolation) or its own time stamps are not increasing."""
    if stamps.size < 2 or time.size < 2 or not np.all(np.diff(stamps) > 0):
        raise RecordingError(f"recording {source}: channel {name!r} has {stamps.size} samples on a time base of "
                             f"its own that is not strictly increasing, the recording has {time.size}")
    own_step = float(np.median(np.diff(stamps)))
    if stamps[0] > time[0] + own_step or stamps[-1] < time[-1] - own_step:
        raise RecordingError(f"recording {source}: channel {name!r} covers t = {stamps[0]:.3f} .. {stamps[-1]:.3f} s, "
                             f"the recording {time[0]:.3f} .. {time[-1]:.3f} s: it cannot be put on one time base")
    rate = f"{1.0 / own_step:.4g} Hz" if own_step > 0 else "?"
    return np.interp(time, stamps, values), f"{rate} -> {1.0 / float(np.median(np.diff(time))):.4g} Hz"


def column_arrays(df: pd.DataFrame, names) -> dict[str, np.ndarray]:
    """Contiguous float64 arrays of the named columns (no copy when already so).

    A DataFrame built from one 2-D array may store its columns strided; the
    per-sample loops are faster on contiguous data.
    """
    return {name: np.ascontiguousarray(df[name].to_numpy(dtype=float)) for name in names}


def validate_recording(df: pd.DataFrame, required: tuple[str, ...] = schema.REQUIRED,
                       source: str = "recording") -> dict[str, np.ndarray]:
    """Raise RecordingError if the recording cannot be analysed (docs/recordings.md):
    a required channel missing or with a non-finite sample, a time base that repeats,
    goes back or has a gap, a newer schema, a sensor outside its physical range (a wrong
    unit), a corrupt sample, a dead, frozen or saturated MAF / p_im, a speed or cam that
    changes, or more than one dual ramp.

    Parameters
    ----------
    df : pandas.DataFrame
        ``time_s`` and the channels, ``attrs["metadata"]`` (schema_version, units_converted).
    required : tuple of str
        The channels that must be present.
    source : str
        Names the recording in the messages.

    Returns
    -------
    dict
        The time base and the required channels as contiguous float arrays
        (:func:`column_arrays`), so the caller need not extract them again.
    """
    if schema.TIME not in df.columns:
        raise RecordingError(f"{source}: missing time channel {schema.TIME!r}")
    if len(df) < 10:
        raise RecordingError(f"{source}: only {len(df)} samples, too short to analyse")
    for name in required:
        if name not in df.columns:
            raise RecordingError(f"{source}: missing required channel {name!r} "
                                 f"[{schema.unit_of(name)}]")
    try:
        arrays = column_arrays(df, (schema.TIME, *required))
    except (TypeError, ValueError):  # locate the culprit only when there is one
        for name in (schema.TIME, *required):
            try:
                df[name].to_numpy(dtype=float)
            except (TypeError, ValueError):
                raise RecordingError(f"{source}: channel {name!r} is not numeric ({df[name].dtype}); "
                                     f"expected numbers in {schema.unit_of(name)}") from None
        raise
    for name, values in arrays.items():
        if not np.isfinite(values.sum()):  # one pass; locate the culprit only if needed
            bad = ~np.isfinite(values)
            k = int(np.argmax(bad))
            where = (f"first at t = {float(arrays[schema.TIME][k]):.3f} s" if name != schema.TIME
                     else f"first at sample {k}")
            raise RecordingError(f"{source}: channel {name!r} has {int(bad.sum())} non-finite "
                                 f"sample(s), {where}")
    _check_time_base(arrays[schema.TIME], source)
    _check_metadata_version(df.attrs.get("metadata") or {}, source)
    converted = (df.attrs.get("metadata") or {}).get("units_converted")
    _check_plausible(arrays, source, converted if isinstance(converted, dict) else None)
    _check_optional_sensors(df, source)
    _check_one_operating_point(arrays, source)
    _check_frozen(arrays, source)
    _check_one_dual_ramp(arrays, source)
    return arrays


#: a step of the time base this many times the typical one, and longer than MAX_GAP_S,
#: is a gap; shorter ones (a few CAN frames lost) shift the time axis by less than the
#: thermocouple and filter time constants
MAX_STEP_RATIO = 5.0
MAX_GAP_S = 0.25
#: the slowest raster a dual-ramp sweep can be analysed at (the filter is 2 Hz) [s]
MAX_SAMPLE_STEP_S = 0.2


def _check_time_base(t: np.ndarray, source: str) -> None:
    """Strictly increasing, and no gap: the observer integrates with one sample time."""
    d = np.diff(t)
    back = np.flatnonzero(d <= 0)
    if back.size:
        k = int(back[0])
        what = (f"repeats t = {t[k]:.4f} s" if d[k] == 0
                else f"goes back by {-d[k]:.4g} s at t = {t[k]:.4f} s")
        raise RecordingError(f"{source}: {schema.TIME!r} {what} (sample {k + 1}; {back.size} such "
                             "step(s)): time must be strictly increasing, one sample per time stamp")
    step = float(np.median(d))
    if step > MAX_SAMPLE_STEP_S:
        raise RecordingError(f"{source}: {schema.TIME!r} steps by {step:.4g} s between samples "
                             f"({1.0 / step:.3g} Hz): time in ms or us instead of s? cellctl needs seconds "
                             f"and at least {1.0 / MAX_SAMPLE_STEP_S:g} Hz")
    k = int(np.argmax(d))
    if d[k] > MAX_STEP_RATIO * step and d[k] > MAX_GAP_S:
        raise RecordingError(f"{source}: {schema.TIME!r} jumps by {d[k]:.4g} s at t = {t[k]:.3f} s, "
                             f"{d[k] / step:.0f} x the {step:.4g} s sample step: samples are missing; the "
                             "observer needs an unbroken record (cut the recording at the gap)")


def _check_metadata_version(meta: dict, source: str) -> None:
    version = meta.get("schema_version")
    if version is None:
        return
    if isinstance(version, bool) or not isinstance(version, (int, float)) or version != int(version):
        raise RecordingError(f"{source}: metadata schema_version={version!r} is not an integer")
    if int(version) > schema.SCHEMA_VERSION:
        raise RecordingError(f"{source}: metadata schema_version={int(version)} is newer than this cellctl "
                             f"reads ({schema.SCHEMA_VERSION}): update cellctl")


#: channels that must move during a sweep: constant throughout means a dead sensor
_MUST_VARY = ("mdot_maf_kg_s", "p_im_pa")
#: optional sensor channels the analysis reads when present (checked like required ones)
_OPTIONAL_READ = ("t_c_out_k",)
#: a sample this many times the top of a channel's physical range is corrupt, not a reading
HARD_RANGE_FACTOR = 10.0
#: below this engine speed no engine runs a sweep (idle is higher): rad/s or rev/s as rpm
MIN_SWEEP_SPEED_RPM = 300.0
#: a sweep is at one speed and one cam point: 1st..99th percentile spread allowed
SPEED_SPREAD_FRACTION = 0.10
CAM_SPREAD_DEG = 5.0
#: MAF samples below zero allowed (noise around a small flow), fraction of the sweep
MAX_NEGATIVE_MAF_FRACTION = 0.005


def _range_error(source: str, name: str, med: float, ch, converted: dict | None = None) -> RecordingError:
    how = (converted or {}).get(name)
    after = f" after converting {how} as the file states," if how else ""
    return RecordingError(f"{source}: channel {name!r} reads {med:.4g} {ch.unit} (median),{after} outside "
                          f"the physical range {ch.lo:g} .. {ch.hi:g} {ch.unit}: wrong unit or a "
                          "broken sensor")


def _check_plausible(arrays: dict[str, np.ndarray], source: str, converted: dict | None = None) -> None:
    """Refuse a recording no analysis can make sense of: a sensor reading outside its
    physical range for most of the sweep (the median) or far outside it at any sample,
    a MAF meter that reads nothing or below zero, or a channel that must move and is
    constant (dead or disconnected sensor). Analysing such data produces a confident,
    absurd result (e.g. a hysteresis of thousands of %)."""
    t = arrays.get(schema.TIME)
    for name, values in arrays.items():
        ch = schema.CHANNELS.get(name)
        if ch is None or ch.group is not schema.Group.SENSOR:
            continue
        med = float(np.median(values))
        if (ch.lo is not None and med < ch.lo) or (ch.hi is not None and med > ch.hi):
            raise _range_error(source, name, med, ch, converted)
        if ch.hi is not None:
            limit = HARD_RANGE_FACTOR * ch.hi
            wild = np.abs(values) > limit
            if wild.any():
                k = int(np.argmax(wild))
                at = f" at t = {float(t[k]):.3f} s" if t is not None else ""
                raise RecordingError(f"{source}: channel {name!r} has {int(wild.sum())} sample(s) beyond "
                                     f"+-{limit:g} {ch.unit} ({HARD_RANGE_FACTOR:g} x its physical range), "
                                     f"the first {float(values[k]):.4g} {ch.unit}{at}: corrupt samples")
    maf = arrays.get("mdot_maf_kg_s")
    if maf is not None and not float(np.median(maf)) > 0.0:
        raise RecordingError(f"{source}: channel 'mdot_maf_kg_s' reads {float(np.median(maf)):.3g} kg/s "
                             "(median): a running engine draws air, the MAF meter is dead or disconnected")
    if maf is not None:
        negative = float(np.mean(maf < 0.0))
        if negative > MAX_NEGATIVE_MAF_FRACTION:
            raise RecordingError(f"{source}: channel 'mdot_maf_kg_s' is below zero on {100 * negative:.1f} % "
                                 f"of the samples (min {float(maf.min()):.3g} kg/s): an offset or sign error "
                                 "of the MAF meter (air flows into the engine)")
    speed = arrays.get("speed_rpm")
    if speed is not None and float(np.median(speed)) < MIN_SWEEP_SPEED_RPM:
        raise RecordingError(f"{source}: channel 'speed_rpm' reads {float(np.median(speed)):.4g} rpm (median), "
                             f"below {MIN_SWEEP_SPEED_RPM:g} rpm where no engine runs a sweep: rad/s or "
                             "rev/s recorded as rpm?")
    for name in _MUST_VARY:
        values = arrays.get(name)
        if values is not None and float(np.ptp(values)) == 0.0:
            raise RecordingError(f"{source}: channel {name!r} is constant ({float(values[0]):.4g} "
                                 f"{schema.unit_of(name)}) throughout a sweep: a dead or disconnected sensor")


def _check_optional_sensors(df: pd.DataFrame, source: str) -> None:
    """Optional sensors the analysis reads: in range when present and finite (a broken
    one, non-finite or <= 0 somewhere, is left out by the analysis, which says so)."""
    for name in _OPTIONAL_READ:
        if name not in df.columns:
            continue
        values = column_arrays(df, [name])[name]
        if not (np.all(np.isfinite(values)) and np.all(values > 0)):
            continue
        ch = schema.CHANNELS[name]
        med = float(np.median(values))
        if not ch.lo <= med <= ch.hi:
            raise _range_error(source, name, med, ch)


def _check_one_operating_point(arrays: dict[str, np.ndarray], source: str) -> None:
    """One sweep is at one speed and one cam point (the map's axes): a stall, a dyno trip,
    a cam step or two sweeps in one file give an eta_v of no operating point."""
    speed = arrays.get("speed_rpm")
    t = arrays[schema.TIME]
    if speed is not None:
        med = float(np.median(speed))
        lo, hi = (float(v) for v in np.percentile(speed, (1, 99)))
        if hi - med > SPEED_SPREAD_FRACTION * med or med - lo > SPEED_SPREAD_FRACTION * med:
            k = int(np.argmax(np.abs(speed - med) > SPEED_SPREAD_FRACTION * med))
            raise RecordingError(f"{source}: channel 'speed_rpm' ranges {lo:.0f} .. {hi:.0f} rpm (1st..99th "
                                 f"percentile) around {med:.0f} rpm, off by more than "
                                 f"{100 * SPEED_SPREAD_FRACTION:g} % from t = {float(t[k]):.3f} s: a sweep is at "
                                 "one speed (a stall, a dyno trip, or two sweeps in one file?)")
    for name in ("ivo_deg", "evc_deg"):
        cam = arrays.get(name)
        if cam is None:
            continue
        lo, hi = (float(v) for v in np.percentile(cam, (1, 99)))
        if hi - lo > CAM_SPREAD_DEG:
            raise RecordingError(f"{source}: channel {name!r} ranges {lo:.1f} .. {hi:.1f} degCA (1st..99th "
                                 f"percentile), more than {CAM_SPREAD_DEG:g} degCA: a sweep is at one cam point")


#: p_im below this share of its range is "low", above 1 - it "high"; a level must be held
#: this long to count (a spike is no ramp)
_RAMP_LEVEL = 0.25
_RAMP_LEVEL_MIN_S = 0.5


def _check_one_dual_ramp(arrays: dict[str, np.ndarray], source: str) -> None:
    """One recording, one dual ramp: p_im goes from low to high and back at most once
    each way. Two sweeps in one file were averaged as one (up = up, down and up again)."""
    p, t = arrays.get("p_im_pa"), arrays[schema.TIME]
    if p is None:
        return
    lo, hi = np.percentile(p, (1, 99))
    if not hi > lo:
        return
    level = np.where(p < lo + _RAMP_LEVEL * (hi - lo), -1, np.where(p > hi - _RAMP_LEVEL * (hi - lo), 1, 0))
    k = np.flatnonzero(level)
    if k.size < 2:
        return
    lv = level[k]
    edges = np.flatnonzero(np.diff(lv)) + 1  # runs of one level among the low/high samples
    starts = np.concatenate(([0], edges))
    ends = np.concatenate((edges, [lv.size])) - 1
    runs = [(int(lv[a]), float(t[k[a]])) for a, b in zip(starts, ends) if t[k[b]] - t[k[a]] >= _RAMP_LEVEL_MIN_S]
    merged = [r for i, r in enumerate(runs) if i == 0 or r[0] != runs[i - 1][0]]
    if len(merged) > 3:
        times = ", ".join(f"{tt:.1f}" for level_, tt in merged if level_ == 1)
        raise RecordingError(f"{source}: 'p_im_pa' rises to its high level {sum(1 for m in merged if m[0] == 1)} "
                             f"times (from t = {times} s): one recording holds one dual-ramp sweep; "
                             "cut it into one file per sweep")


#: a stuck run shorter than this is a quantised hold, not a frozen sensor [s]
MIN_FROZEN_S = 1.0
#: ... and counts only if the partner channel moves this share of its range meanwhile
FROZEN_PARTNER_MOVE = 0.25
_FROZEN_PARTNERS = (("mdot_maf_kg_s", "p_im_pa"), ("p_im_pa", "mdot_maf_kg_s"))


def _check_frozen(arrays: dict[str, np.ndarray], source: str) -> None:
    """A MAF or manifold pressure that repeats one value exactly while the other moves
    a lot is frozen (a stuck CAN signal, a hung logger) or saturated at the end of its
    range: either way its eta_v over that stretch is invented."""
    t = arrays[schema.TIME]
    for name, partner in _FROZEN_PARTNERS:
        v, w = arrays.get(name), arrays.get(partner)
        if v is None or w is None:
            continue
        same = np.concatenate(([0], (v[1:] == v[:-1]).astype(np.int8), [0]))
        edges = np.diff(same)
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)  # runs v[s..e] equal
        w_range = float(np.ptp(w))
        for s, e in zip(starts, ends):
            duration = float(t[e] - t[s])
            if duration < MIN_FROZEN_S:
                continue
            moved = float(np.ptp(w[s:e + 1])) / w_range if w_range > 0 else 0.0
            if moved >= FROZEN_PARTNER_MOVE:
                raise RecordingError(
                    f"{source}: channel {name!r} reads exactly {float(v[s]):.6g} {schema.unit_of(name)} for "
                    f"{duration:.1f} s (t = {float(t[s]):.2f} .. {float(t[e]):.2f} s) while {partner!r} moves "
                    f"{100 * moved:.0f} % of its range: a frozen sensor, or one saturating at the end of "
                    "its range")


#: plausible geometry and gas figures of any engine a cell runs: (lo, hi, unit, what a
#: value outside most likely is). Volumes are bounded relative to the displacement.
_GEOMETRY_RANGES = {
    "displacement_m3": (1e-5, 0.5, "m^3", "litres or cm^3 instead of m^3?"),
    "volumes_m3": (0.02, 500.0, "x displacement_m3", "litres instead of m^3, or a wrong volume?"),
    "gas_constant_j_kg_k": (200.0, 400.0, "J/(kg K)", "air is 287; kJ instead of J?"),
    "sample_rate_hz": (0.1, 1e5, "Hz", "give it in Hz, or leave it out (then the time base decides)"),
}


_VOLUME_ABSOLUTE_M3 = (1e-6, 10.0)


def geometry_number(name: str, value, source: str = "", displacement_m3: float | None = None) -> float:
    """One geometry or gas figure as a float, refused when not a number or implausible.

    Parameters
    ----------
    name : str
        ``displacement_m3``, ``volumes_m3[i]``, ``gas_constant_j_kg_k`` or ``sample_rate_hz``.
    value
        As given (metadata is JSON: it may be a string, a list, ...).
    source : str
        Prefix of the message, e.g. ``"recording metadata "``.
    displacement_m3 : float, optional
        For a volume: its plausible range is relative to the displacement.

    Raises
    ------
    RecordingError
        Not a finite number, or outside the plausible range (the message says which).
    """
    key = name.split("[")[0]
    lo, hi, unit, hint = _GEOMETRY_RANGES[key]
    try:
        if isinstance(value, bool):
            raise TypeError
        number = float(value)
    except (TypeError, ValueError):
        raise RecordingError(f"{source}{name}={value!r} is not a number") from None
    scale = 1.0
    if key == "volumes_m3":
        if displacement_m3:
            scale = displacement_m3
        else:  # no displacement to compare with: any intake volume of any engine
            lo, hi, unit = _VOLUME_ABSOLUTE_M3 + ("m^3",)
    if not (np.isfinite(number) and lo * scale <= number <= hi * scale):
        shown = (f"{lo:g} .. {hi:g} {unit}" if scale == 1.0
                 else f"{lo * scale:.3g} .. {hi * scale:.3g} m^3 ({lo:g} .. {hi:g} {unit})")
        raise RecordingError(f"{source}{name}={number:g} is outside the plausible {shown}: {hint}")
    return number


def geometry_volumes(value, source: str = "", displacement_m3: float | None = None) -> tuple[float, float, float]:
    """``[V1, V2, V3]`` as given (metadata JSON, a config) as three checked floats [m^3].

    Parameters
    ----------
    value
        A sequence of three numbers.
    source : str
        Prefix of the message, e.g. ``"recording metadata "``.
    displacement_m3 : float, optional
        The volumes' plausible range is relative to it when given.

    Raises
    ------
    RecordingError
        Not three numbers, or one implausible (:func:`geometry_number`).
    """
    if isinstance(value, (str, bytes, dict)) or not hasattr(value, "__len__") or len(value) != 3:
        raise RecordingError(f"{source}volumes_m3={value!r} must be a list of three volumes "
                             "[V1, V2, V3] in m^3")
    return tuple(geometry_number(f"volumes_m3[{i}]", v, source, displacement_m3=displacement_m3)
                 for i, v in enumerate(value))


def read_recording(recording, validate: bool = True) -> tuple[pd.DataFrame, dict]:
    """A recorded sweep as ``(DataFrame, metadata)``.

    Parameters
    ----------
    recording : str, os.PathLike or pandas.DataFrame
        An MDF4 file (``.mf4``) or a DataFrame with ``attrs["metadata"]``.
    validate : bool
        Check the time base and the required channels (``schema.REQUIRED``).

    Raises
    ------
    RecordingError
        Missing file, not an MDF, or a missing / non-finite required channel (the
        message names it).
    """
    if isinstance(recording, pd.DataFrame):
        df, source = recording, "recording"
        meta = dict(df.attrs.get("metadata") or {})
    elif isinstance(recording, (str, os.PathLike)):
        path = Path(recording)
        df, meta = _read_mdf(path)
        source = str(path)
    else:
        raise RecordingError(f"recording must be an MDF4 path or a DataFrame, not {type(recording).__name__}")
    if "live_eta_v" in meta:
        live = clean_live_eta_v(meta["live_eta_v"])
        meta = {k: v for k, v in meta.items() if k != "live_eta_v"} if live is None else {**meta, "live_eta_v": live}
        if not isinstance(recording, pd.DataFrame):  # never change the caller's frame
            df.attrs["metadata"] = meta
    if validate:
        validate_recording(df, source=source)
    return df, meta


def clean_live_eta_v(live) -> dict | None:
    """The ``live_eta_v`` metadata reduced to what can be drawn and compared: per ramp,
    finite (p_im_pa, eta_v) pairs of equal-length number lists, two at least; None when
    no ramp is left. It is a preliminary curve shown beside the result, never an input
    of the analysis, so a malformed one (another tool's, a hand-edited file) is dropped
    rather than failing the analysis or the report."""
    if not isinstance(live, dict):
        return None
    out: dict = {"preliminary": bool(live.get("preliminary", True))}
    for ramp in ("up", "down"):
        pts = live.get(ramp)
        if not isinstance(pts, dict):
            continue
        p, e = pts.get("p_im_pa"), pts.get("eta_v")
        if not isinstance(p, (list, tuple)) or not isinstance(e, (list, tuple)) or len(p) != len(e):
            continue
        try:
            p_arr, e_arr = np.asarray(p, dtype=float), np.asarray(e, dtype=float)
        except (TypeError, ValueError):
            continue
        if p_arr.ndim != 1:
            continue
        ok = np.isfinite(p_arr) & np.isfinite(e_arr)
        if ok.sum() >= 2:
            out[ramp] = {"p_im_pa": p_arr[ok].tolist(), "eta_v": e_arr[ok].tolist()}
    return out if ("up" in out or "down" in out) else None
