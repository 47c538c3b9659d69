"""A headless Chromium for the console's browser tests, its screenshot and its latency bench.

Playwright's sync API driving the system's Chromium (Debian: ``apt-get install chromium``)
through ``executable_path``: no browser is ever downloaded, nothing leaves loopback
(background networking, component updates, sync and QUIC are off), and every launch gets
a fresh user-data directory.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from contextlib import contextmanager

DEFAULT_CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def chromium_path() -> str:
    """Debian's Chromium, or ``$CELLCTL_CHROMIUM``."""
    return os.environ.get("CELLCTL_CHROMIUM") or DEFAULT_CHROMIUM


def unavailable() -> str | None:
    """Why no browser can be driven here (None: it can)."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright is not installed (pip install -e '.[dev]')"
    exe = chromium_path()
    if not (os.path.isfile(exe) and os.access(exe, os.X_OK)):
        return f"no Chromium at {exe} (apt-get install chromium, or set CELLCTL_CHROMIUM)"
    return None


@contextmanager
def chromium_page(viewport: dict | None = None):
    """A page of a fresh headless Chromium; closed (and its profile removed) on exit."""
    from playwright.sync_api import sync_playwright

    profile = tempfile.mkdtemp(prefix="cellctl-chromium-")
    try:
        with sync_playwright() as pw:
            ctx = pw.chromium.launch_persistent_context(
                profile, executable_path=chromium_path(), args=CHROMIUM_ARGS, headless=True,
                viewport=viewport or {"width": 1280, "height": 900},
                # the page's CSP forbids eval, which Playwright's wait_for_function needs;
                # the CSP itself is checked on the response headers (tests/console)
                bypass_csp=True)
            try:
                yield ctx.pages[0] if ctx.pages else ctx.new_page()
            finally:
                ctx.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)
