"""What the cell tells its peers about files: paths relative to the state directory.

Status, events, sweep documents and the data queryables answer anyone who reaches the
cell's port. An absolute path of the state directory (``/home/ops/cells/c3/state/...``)
says more than they need about the machine (user names, layout); the peers that need a
file get it over zenoh (a worker fetches a recording it cannot read), so what goes out
names files relative to the state directory (``recordings/s0001.a1.mf4``,
``report/index.html``). The journal, the logs and the local progress keep absolute paths.
"""

from __future__ import annotations

import os
from pathlib import Path


def relative_to_state(value, state_dir: str | Path | None):
    """``value`` with every string's state-directory prefix removed (dicts and lists are
    walked, other values returned as they are): ``/abs/state/recordings/a.mf4`` ->
    ``recordings/a.mf4``, the state directory itself -> ``.``; text around a path (an
    event's message) is kept.

    Parameters
    ----------
    value : str, dict, list, tuple or any
    state_dir : path or None
        None: ``value`` unchanged.
    """
    if state_dir is None:
        return value
    prefixes = {str(Path(state_dir)), os.path.realpath(state_dir)}
    return _strip(value, sorted(prefixes, key=len, reverse=True))


def _strip(value, prefixes: list[str]):
    if isinstance(value, str):
        for prefix in prefixes:
            if prefix in value:
                value = value.replace(prefix + os.sep, "")
                value = value if value != prefix else "."
        return value
    if isinstance(value, dict):
        return {k: _strip(v, prefixes) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strip(v, prefixes) for v in value]
    return value


def peer_path(path: str | Path | None, state_dir: str | Path | None) -> str | None:
    """One file's path as peers see it: relative to the state directory when it lies in it
    (``recordings/s0001.a1.mf4``), else its file name only.

    Parameters
    ----------
    path : path or None
        None stays None.
    state_dir : path or None
        None: the file name only.
    """
    if path is None:
        return None
    p = Path(path)
    if state_dir is not None:
        for root in (Path(state_dir), Path(os.path.realpath(state_dir))):
            try:
                return p.relative_to(root).as_posix()
            except ValueError:
                pass
    return p.name
