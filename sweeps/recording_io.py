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


def _read_mdf(path: Path) -> tuple[pd.DataFrame, dict]:
    if not path.exists():
        raise RecordingError(f"recording not found: {path}")
    if path.is_dir():
        raise RecordingError(f"recording is a directory, not an MDF4 file: {path}")
    from asammdf import MDF  # heavy import, only for files

    mdf, failure = _open_mdf(MDF, path)
    if mdf is None:
        raise RecordingError(f"not a readable MDF4 recording: {path} ({failure})")
    try:
        meta = parse_metadata_comment(mdf.header.comment)
        wanted: list[tuple[str, int, int]] = []
        seen: set[str] = set()
        for gi, group in enumerate(mdf.groups):
            master = mdf.masters_db.get(gi)
            for ci, ch in enumerate(group.channels):
                if ci != master and ch.name not in seen and ch.name != schema.TIME:
                    seen.add(ch.name)
                    wanted.append((ch.name, gi, ci))
        if not wanted:
            raise RecordingError(f"recording {path} has no channels")
        signals = mdf.select([(None, gi, ci) for _, gi, ci in wanted])  # one pass: much faster than get()
        time = np.asarray(signals[0].timestamps, dtype=float)
        columns: dict[str, np.ndarray] = {}
        for (name, _, _), sig in zip(wanted, signals):
            if len(sig.timestamps) != len(time):
                raise RecordingError(f"recording {path}: channel {name!r} has {len(sig.timestamps)} "
                                     f"samples, expected {len(time)} (one raster per recording)")
            columns[name] = np.asarray(sig.samples, dtype=float)
    finally:
        mdf.close()
    df = pd.DataFrame({schema.TIME: time, **columns})
    df.attrs["metadata"] = meta
    return df, meta


def column_arrays(df: pd.DataFrame, names) -> dict[str, np.ndarray]:
    """Contiguous float64 arrays of the named columns (no copy when already so).

    A DataFrame built from one 2-D array may store its columns strided; the
    per-sample loops are faster on contiguous data.
    """
    return {name: np.ascontiguousarray(df[name].to_numpy(dtype=float)) for name in names}


def validate_recording(df: pd.DataFrame, required: tuple[str, ...] = schema.REQUIRED,
                       source: str = "recording") -> dict[str, np.ndarray]:
    """Raise RecordingError if a required channel is missing or has a non-finite sample.

    Returns the time base and the required channels as contiguous float arrays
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
    arrays = column_arrays(df, (schema.TIME, *required))
    for name, values in arrays.items():
        if not np.isfinite(values.sum()):  # one pass; locate the culprit only if needed
            bad = ~np.isfinite(values)
            k = int(np.argmax(bad))
            raise RecordingError(f"{source}: channel {name!r} has {int(bad.sum())} non-finite "
                                 f"sample(s), first at t = {float(arrays[schema.TIME][k]):.3f} s")
    t = arrays[schema.TIME]
    if not np.all(t[1:] > t[:-1]):
        raise RecordingError(f"{source}: {schema.TIME!r} is not strictly increasing")
    _check_plausible(arrays, source)
    return arrays


#: channels that must move during a sweep: constant throughout means a dead sensor
_MUST_VARY = ("mdot_maf_kg_s", "p_im_pa")


def _check_plausible(arrays: dict[str, np.ndarray], source: str) -> None:
    """Refuse a recording no analysis can make sense of: a sensor reading outside its
    physical range for most of the sweep (the median), a MAF meter that reads nothing, or
    a channel that must move and is constant (dead or disconnected sensor). Analysing such
    data produces a confident, absurd result (e.g. a hysteresis of thousands of %)."""
    for name, values in arrays.items():
        ch = schema.CHANNELS.get(name)
        if ch is None or ch.group is not schema.Group.SENSOR:
            continue
        med = float(np.median(values))
        if (ch.lo is not None and med < ch.lo) or (ch.hi is not None and med > ch.hi):
            raise RecordingError(f"{source}: channel {name!r} reads {med:.4g} {ch.unit} (median), outside "
                                 f"the physical range {ch.lo:g} .. {ch.hi:g} {ch.unit}: wrong unit or a "
                                 "broken sensor")
    maf = arrays.get("mdot_maf_kg_s")
    if maf is not None and not float(np.median(maf)) > 0.0:
        raise RecordingError(f"{source}: channel 'mdot_maf_kg_s' reads {float(np.median(maf)):.3g} kg/s "
                             "(median): a running engine draws air, the MAF meter is dead or disconnected")
    for name in _MUST_VARY:
        values = arrays.get(name)
        if values is not None and float(np.ptp(values)) == 0.0:
            raise RecordingError(f"{source}: channel {name!r} is constant ({float(values[0]):.4g} "
                                 f"{schema.unit_of(name)}) throughout a sweep: a dead or disconnected sensor")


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
    if validate:
        validate_recording(df, source=source)
    return df, meta
