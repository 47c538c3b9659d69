"""Campaign results for people: per-sweep figures and one self-contained HTML report.

``build_report(state_dir) -> Path`` is what ``cellctl run`` / ``cellctl demo`` call at
the end, and what ``cellctl report STATE_DIR`` runs on demand.
"""

from __future__ import annotations


def build_report(state_dir, out=None, progress=None, embed: bool = False, method: str | None = None):
    """Build the HTML report of a state directory; see :func:`cellctl.report.html.build_report`.

    Returns the path of the HTML file (``STATE_DIR/report/index.html`` by default).
    """
    from cellctl.report.html import build_report as _build

    return _build(state_dir, out=out, progress=progress, embed=embed, method=method)


def update_sweep_figures(state_dir, sweep_id: str, out=None):
    """Draw one analysed sweep's figures into the report cache now (daemon hook, optional).

    See :func:`cellctl.report.html.update_sweep_figures`.
    """
    from cellctl.report.figure_cache import update_sweep_figures as _update

    return _update(state_dir, sweep_id, out=out)
