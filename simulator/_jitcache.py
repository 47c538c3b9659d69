"""Keep numba's on-disk cache honest.

numba's ``cache=True`` keys a compiled function on its own source file only, yet the
kernels freeze module constants (the index layout of :mod:`simulator.layout`) and
inline functions of other files. After any edit of a simulator source file the
cache could silently hold code compiled against the old layout, so: hash the package
sources and, if they changed since the cache was written, delete the cache files
before anything is compiled or loaded.
"""

from __future__ import annotations

import hashlib
from pathlib import Path


def invalidate_stale_cache() -> None:
    pkg = Path(__file__).parent
    digest = hashlib.sha256()
    for src in sorted(pkg.glob("*.py")):
        digest.update(src.name.encode())
        digest.update(src.read_bytes())
    cache = pkg / "__pycache__"
    stamp = cache / "numba_sources.sha256"
    want = digest.hexdigest()
    try:
        if stamp.read_text() == want:
            return
    except OSError:
        pass
    try:
        cache.mkdir(exist_ok=True)
        for f in list(cache.glob("*.nbi")) + list(cache.glob("*.nbc")):
            f.unlink(missing_ok=True)
        stamp.write_text(want)
    except OSError:  # read-only install: numba falls back to its own cache location
        pass
