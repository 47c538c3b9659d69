"""Campaign results for people: per-sweep figures and one self-contained HTML report.

``build_report(state_dir) -> Path`` is what ``cellctl run`` / ``cellctl demo`` call at
the end, and what ``cellctl report STATE_DIR`` runs on demand.
"""

from __future__ import annotations


def build_report(state_dir, out=None, progress=None, embed: bool = False, method: str = "observer"):
    """Build the HTML report of a state directory; see :func:`cellctl.report.html.build_report`.

    Returns the path of the HTML file (``STATE_DIR/report/index.html`` by default).
    """
    from cellctl.report.html import build_report as _build

    return _build(state_dir, out=out, progress=progress, embed=embed, method=method)
