"""Recording: the control loop's sample buffer and the crash-safe MDF4 writer.

:class:`RecordingBuffer` is what the 100 Hz loop appends to: one preallocated float64
array per channel, grown by doubling, so an append is a handful of stores and never a
DataFrame operation. :meth:`RecordingBuffer.to_frame` gives the in-memory recording
(``time_s`` + schema channels, ``attrs["metadata"]``).

:func:`write_recording` writes exactly the layout of docs/architecture.md ("MDF4
layout"): asammdf, MDF 4.10, one channel group on a common time base (seconds), one
``Signal`` per column with the schema's name, unit and description, the metadata as
JSON in the header comment, the run's key facts also as the header's common
properties (engine, speed, cams, sweep id, campaign, version; author / project /
subject) and a channel-group comment, so MDF viewers show them as they are; written to ``NAME.mf4.part``, flushed, ``fsync``ed, then
``os.replace``d to ``NAME.mf4`` and the directory entry fsynced, so a crash leaves
either no file or a complete one, never a half file that looks complete. During a long
sweep the runner checkpoints the data so far to ``NAME.mf4.part`` (``checkpoint=True``),
so a crash loses at most the last few seconds, and what it leaves is named as partial.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from sweeps import schema


class RecordingBuffer:
    """Append-only column store for the control loop.

    Parameters
    ----------
    channels : iterable of str
        Channel names (schema names); ``time_s`` is implicit.
    capacity : int
        Initial number of rows (grown by doubling when full).
    """

    def __init__(self, channels: Iterable[str], capacity: int = 4096):
        self.channels: tuple[str, ...] = tuple(c for c in channels if c != schema.TIME)
        if len(set(self.channels)) != len(self.channels):
            raise ValueError("RecordingBuffer: duplicate channel names")
        cap = max(int(capacity), 16)
        self._t = np.empty(cap)
        self._cols = {c: np.empty(cap) for c in self.channels}
        self.n = 0

    def __len__(self) -> int:
        return self.n

    def _grow(self) -> None:
        cap = 2 * len(self._t)
        self._t = np.resize(self._t, cap)
        for c in self.channels:
            self._cols[c] = np.resize(self._cols[c], cap)

    def append(self, time_s: float, values: Mapping[str, float]) -> None:
        """Append one row; a channel missing from ``values`` is stored as NaN."""
        if self.n == len(self._t):
            self._grow()
        i = self.n
        self._t[i] = time_s
        nan = math.nan
        for c, col in self._cols.items():
            v = values.get(c, nan)
            col[i] = nan if v is None else v
        self.n = i + 1

    def column(self, name: str) -> np.ndarray:
        """A view of the rows recorded so far (``time_s`` or a channel)."""
        if name == schema.TIME:
            return self._t[: self.n]
        return self._cols[name][: self.n]

    def to_frame(self, metadata: Mapping | None = None):
        """The recording as a DataFrame (copies), ``attrs["metadata"]`` set."""
        import pandas as pd

        data = {schema.TIME: self._t[: self.n].copy()}
        data.update({c: self._cols[c][: self.n].copy() for c in self.channels})
        df = pd.DataFrame(data)
        df.attrs["metadata"] = dict(metadata or {})
        return df


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    if hasattr(o, "model_dump"):
        return o.model_dump(mode="json")
    if hasattr(o, "__dataclass_fields__"):
        from dataclasses import asdict

        return asdict(o)
    raise TypeError(f"metadata value of type {type(o).__name__} is not JSON-serialisable")


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory fds
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def header_properties(metadata: Mapping, df=None) -> dict[str, str]:
    """The run as MDF4 header common properties (HDcomment ``<common_properties>``).

    MDF viewers (asammdf GUI, CANape, MDF Validator) show these as the file's properties,
    without parsing the JSON metadata in the header text: engine, speed, cam point, sweep
    id, campaign, software version, and the standard author / project / subject. A cam
    timing the sweep left to the engine default is the mean of its channel in ``df``.
    """
    import cellctl

    sweep = metadata.get("sweep") or {}

    def num(key: str, unit: str) -> str | None:
        v = sweep.get(key)
        if v is None and df is not None and key in getattr(df, "columns", ()) and len(df):
            v = round(float(np.nanmean(df[key].to_numpy(dtype=float))), 1)
        return None if v is None or not math.isfinite(float(v)) else f"{float(v):g} {unit}"

    props = {
        "author": str(metadata.get("author") or metadata.get("operator") or "cellctl"),
        "project": str(metadata.get("campaign") or "cellctl"),
        "subject": str(metadata.get("engine_name") or "engine"),
        "engine": metadata.get("engine_name"),
        "engine_file_sha256": metadata.get("engine_file_sha256"),
        "speed": num("speed_rpm", "rpm"),
        "ivo": num("ivo_deg", "deg BTDC"),
        "evc": num("evc_deg", "deg ATDC"),
        "p_im_range": (f"{float(sweep['p_min_pa']) / 1e3:g}-{float(sweep['p_max_pa']) / 1e3:g} kPa"
                       if sweep.get("p_min_pa") is not None and sweep.get("p_max_pa") is not None else None),
        "ramp": num("t_ramp_s", "s"),
        "sweep_id": metadata.get("sweep_id"),
        "attempt": metadata.get("attempt"),
        "campaign": metadata.get("campaign"),
        "producer": metadata.get("producer"),
        "status": metadata.get("status"),
        "software_version": str(metadata.get("software_version") or cellctl.__version__),
    }
    return {k: str(v) for k, v in props.items() if v is not None and v != ""}


def channel_group_comment(metadata: Mapping) -> str:
    """What the one channel group is, in a line an MDF viewer shows beside it."""
    sweep = metadata.get("sweep") or {}
    what = "cellctl dual-ramp MAP sweep"
    if sweep.get("speed_rpm") is not None:
        what += f" at {float(sweep['speed_rpm']):g} rpm"
    if sweep.get("ivo_deg") is not None and sweep.get("evc_deg") is not None:
        what += f", IVO {float(sweep['ivo_deg']):g} deg BTDC / EVC {float(sweep['evc_deg']):g} deg ATDC"
    if metadata.get("sweep_id"):
        what += f" (sweep {metadata['sweep_id']})"
    return (what + ": all channels on one time base [s], SI units; run metadata as JSON in the "
            "file header")


def header_comment_xml(text: str, properties: Mapping[str, str]) -> str:
    """HDcomment XML: ``text`` (the JSON metadata) in <TX>, ``properties`` as
    <common_properties> (asammdf parses them into author, project, subject ...)."""
    import xml.etree.ElementTree as ET

    root = ET.Element("HDcomment")
    ET.SubElement(root, "TX").text = text
    common = ET.SubElement(root, "common_properties")
    for name, value in properties.items():
        ET.SubElement(common, "e", name=name).text = value
    return ET.tostring(root, encoding="unicode")


def write_recording(df, path: str | Path, metadata: Mapping | None = None, *,
                    checkpoint: bool = False) -> Path:
    """Write a recording DataFrame to MDF4, atomically (see the module docstring).

    Parameters
    ----------
    df : pandas.DataFrame
        ``time_s`` column plus channel columns. Schema channels get the schema's unit
        and description; other columns are written with an empty unit.
    path : path
        Destination; must end in ``.mf4``. Its directory is created if missing.
    metadata : mapping, optional
        JSON-serialisable metadata; defaults to ``df.attrs["metadata"]``.
    checkpoint : bool
        Write the data so far to ``NAME.mf4.part`` instead (via ``NAME.mf4.part.tmp``,
        so the checkpoint itself is never torn): what a crash mid-sweep leaves behind.
        The final write replaces it.

    Returns
    -------
    Path
        The path written (``NAME.mf4``, or ``NAME.mf4.part`` for a checkpoint).
    """
    from asammdf import MDF, Signal

    path = Path(path)
    if path.suffix.lower() != ".mf4":
        raise ValueError(f"recording path must end in .mf4: {path}")
    if schema.TIME not in df.columns:
        raise ValueError("recording DataFrame has no time_s column")
    if metadata is None:
        metadata = df.attrs.get("metadata", {})
    comment = json.dumps(dict(metadata), default=_json_default)

    t = np.ascontiguousarray(df[schema.TIME].to_numpy(dtype=float))
    if t.size and np.any(np.diff(t) < 0):
        raise ValueError("recording time_s must be non-decreasing")
    signals = []
    for name in df.columns:
        if name == schema.TIME:
            continue
        ch = schema.CHANNELS.get(name)
        signals.append(Signal(samples=np.ascontiguousarray(df[name].to_numpy(dtype=float)),
                              timestamps=t, name=name, unit=ch.unit if ch else "",
                              comment=ch.description if ch else ""))
    mdf = MDF(version="4.10")
    if signals:
        mdf.append(signals, common_timebase=True, comment=channel_group_comment(metadata))
    mdf.header.comment = header_comment_xml(comment, header_properties(metadata, df))

    path.parent.mkdir(parents=True, exist_ok=True)
    part = path.with_name(path.name + ".part")
    if checkpoint:
        path, part = part, part.with_name(part.name + ".tmp")
    try:
        # save into an open file: given a name, asammdf would append its own suffix
        with open(part, "wb") as fh:
            mdf.save(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(part, path)
    except BaseException:
        part.unlink(missing_ok=True)
        raise
    finally:
        mdf.close()
    _fsync_dir(path.parent)
    return path


def read_metadata(path: str | Path) -> dict:
    """The metadata dict of an MDF4 recording written by :func:`write_recording`."""
    import xml.etree.ElementTree as ET

    from asammdf import MDF

    mdf = MDF(str(path))
    try:
        comment = mdf.header.comment
    finally:
        mdf.close()
    text = comment
    if comment.lstrip().startswith("<"):
        tx = ET.fromstring(comment).find("TX")
        text = tx.text if tx is not None else ""
    return json.loads(text or "{}")
