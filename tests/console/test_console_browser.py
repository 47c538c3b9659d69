"""The console in a real browser (Playwright driving Debian's Chromium), on a real campaign.

``cellctl demo --console``'s code path (:func:`cellctl.demo.run_demo` with ``web_bind``)
runs a short campaign on the simulated engine with the real daemon in a subprocess; the
page must show the live eta_v and the map, pause the daemon (checked over zenoh as
``cellctl status`` does), resume it and see the campaign complete. Skipped, with the
reason, where no Chromium or no playwright is installed.

``CELLCTL_CONSOLE_SCREENSHOT=docs/figures/console.png`` also saves the page mid-campaign
(the README's screenshot).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from cellctl.console.browser import unavailable
from tests.console.conftest import CREDENTIAL, ROOT, free_port, short_campaign, wait_for

WHY = unavailable()
pytestmark = pytest.mark.skipif(WHY is not None, reason=f"no browser for the console tests: {WHY}")

PACE = "x5"  # slow enough to click pause in the second or third sweep; the campaign takes ~25 s


def start_demo(tmp_path: Path, web_port: int) -> tuple[subprocess.Popen, Path, str]:
    camp = short_campaign(tmp_path / "camp.toml", free_port(), cell_id="browser")
    sd = tmp_path / "state"
    code = ("import sys; from pathlib import Path; from cellctl.demo import run_demo; "
            "run_demo(state_dir=Path(sys.argv[1]), pace=sys.argv[2], campaign_path=Path(sys.argv[3]), "
            "web_bind=sys.argv[4], web_keep_s=120)")
    log = open(tmp_path / "demo.log", "w")
    proc = subprocess.Popen([sys.executable, "-c", code, str(sd), PACE, str(camp), f"127.0.0.1:{web_port}"],
                            cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, env={**os.environ, "COLUMNS": "200"})
    url = f"http://127.0.0.1:{web_port}/"

    def serving():
        assert proc.poll() is None, (tmp_path / "demo.log").read_text()
        try:
            return urllib.request.urlopen(url, timeout=2).status == 200
        except OSError:
            return False
    wait_for(serving, 60, "the console serving")
    return proc, sd, url


def daemon_state(sd: Path) -> str | None:
    """The daemon's state as `cellctl status` sees it: over zenoh, verified with the pinned key."""
    import json

    from adapters.zenoh_session import open_session
    from cellctl.auth import pinned_key
    from cellctl.daemon import connect_endpoint
    from cellctl.status import CellClient

    info = json.loads((sd / "daemon.json").read_text())
    session = open_session(connect=[connect_endpoint(info["endpoints"][0])])
    try:
        st = CellClient(session, info["cell_id"], timeout_s=3.0, cell_key=pinned_key(info["cell_id"], sd)).status()
        return st["state"] if st else None
    finally:
        session.close()


def command(page, name: str) -> str:
    page.click(f"#commands button[data-cmd={name}]")
    page.fill("#cmd-credential", CREDENTIAL)
    page.fill("#cmd-reason", f"browser test {name}")
    page.click("#cmd-send")
    page.wait_for_function("() => /^\\w+(:| refused)/.test(document.getElementById('cmd-reply').textContent) "
                           "&& !document.getElementById('cmd-reply').textContent.endsWith('sending ...')",
                           timeout=20_000)
    return page.inner_text("#cmd-reply")


def test_demo_campaign_live_on_the_page_pause_resume_complete(tmp_path):
    from cellctl.console.browser import chromium_page

    proc, sd, url = start_demo(tmp_path, free_port())
    errors: list[str] = []
    try:
        with chromium_page() as page:
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(url)
            # the live eta_v curve grows during the sweep, the map fills after the first analysis
            page.wait_for_function("+document.getElementById('eta-count').dataset.points > 0", timeout=60_000)
            page.wait_for_function("document.querySelector('#map-table td.value') !== null", timeout=60_000)
            cell = page.locator("#map-table td.value").first
            assert 0.3 < float(cell.inner_text()) < 1.3
            assert "observer DRA" in cell.get_attribute("data-source")
            shot = os.environ.get("CELLCTL_CONSOLE_SCREENSHOT")
            if shot:
                page.set_viewport_size({"width": 1280, "height": 1000})
                page.wait_for_timeout(500)
                page.screenshot(path=shot, full_page=True)

            reply = command(page, "pause")
            assert reply.startswith("pause:"), reply
            wait_for(lambda: daemon_state(sd) == "paused", 20, "the daemon paused")
            page.wait_for_function("document.getElementById('state').textContent === 'paused'", timeout=10_000)

            reply = command(page, "resume")
            assert reply.startswith("resume:"), reply
            page.wait_for_function("document.getElementById('state').textContent === 'done'", timeout=90_000)
            page.wait_for_function("document.getElementById('campaign-name').textContent.includes('completed')",
                                   timeout=30_000)
            # the results follow the last analysis (asked for when the cell's counts change)
            page.wait_for_function("document.querySelectorAll('#results tbody tr').length >= 3", timeout=20_000)
            kinds = page.locator("#events li .kind").all_inner_texts()
            assert "command" in kinds
            # the demo prints its tables and keeps the page up after the campaign
            log = tmp_path / "demo.log"
            wait_for(lambda: "still serving" in log.read_text(), 120, "the console kept up after the campaign")
            page.reload()
            page.wait_for_function("document.getElementById('state').textContent === 'done'", timeout=10_000)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)  # ends the console's keep-alive period
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
    assert not errors, errors
    assert "campaign completed" in (tmp_path / "demo.log").read_text()


def test_wrong_credential_shows_the_refusal_on_the_page(tmp_path):
    """The page shows the daemon's refusal and the command goes nowhere (a fake cell with
    an empty state directory: no map, no results, which the page must survive too)."""
    from cellctl.console import ConsoleServer
    from cellctl.console.browser import chromium_page
    from tests.console.conftest import FakeCell

    cell = FakeCell(tmp_path, cell_id="refusing")
    web = ConsoleServer(cell.cell_id, cell.endpoint, "127.0.0.1:0").start()
    try:
        assert web.link.wait_connected(15)
        with chromium_page(viewport={"width": 390, "height": 844}) as page:  # a phone
            page.goto(web.url)
            page.wait_for_selector("#stream.on", timeout=20_000)
            page.wait_for_function("document.getElementById('state').textContent === 'running'", timeout=20_000)
            # limit and suspender events appear as they happen, highlighted
            cell.put("events", {"time": time.time(), "kind": "limit_trip", "message": "p_im 260 kPa over 250 kPa",
                                "data": {}})
            cell.put("events", {"time": time.time(), "kind": "suspender", "message": "oil temperature high",
                                "data": {}})
            page.wait_for_selector("#events li.bad.fresh", timeout=10_000)
            assert "260 kPa" in page.inner_text("#events li.bad")
            assert "oil temperature" in page.inner_text("#events li.warn")
            page.click("#commands button[data-cmd=abort]")
            page.fill("#cmd-credential", "wrong-credential")
            page.click("#cmd-send")
            page.wait_for_selector("#cmd-reply.refused", timeout=20_000)
            assert "refused" in page.inner_text("#cmd-reply")
            assert page.input_value("#cmd-credential") == ""  # not kept in the page
            # readable on a phone: nothing wider than the screen but the scrolling tables
            overflow = page.evaluate("document.documentElement.scrollWidth")
            assert overflow <= 390 + 1, overflow
        assert cell.commands == []
    finally:
        web.stop()
        cell.close()


def test_the_pages_own_arrays_stay_capped_on_a_long_sweep(tmp_path):
    """A long sweep's trace and live eta_v: the page keeps at most the server's caps
    (thinning old rows, as the console server does), and one very long document does not
    overflow the page's call stack (no push(...spread))."""
    from cellctl.console import ConsoleServer
    from cellctl.console.browser import chromium_page
    from cellctl.console.cell_link import MAX_ETA_POINTS, MAX_TRACE_ROWS
    from tests.console.conftest import FakeCell, sweep_documents

    cell = FakeCell(tmp_path, cell_id="longsweep")
    web = ConsoleServer(cell.cell_id, cell.endpoint, "127.0.0.1:0").start()
    errors: list[str] = []
    try:
        assert web.link.wait_connected(15)
        with chromium_page() as page:
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(web.url)
            page.wait_for_selector("#stream.on", timeout=20_000)
            start = sweep_documents("s0009")[0]
            cell.put_sweep(start)
            n = 1000
            for k in range(12):  # 12 000 rows of trace, 12 000 eta_v points
                t = [k * n + i * 0.01 for i in range(n)]
                cell.put_sweep({"sweep_id": "s0009", "attempt": 1, "kind": "progress", "phase": "sweep",
                                "fraction": k / 12, "cell_time_s": t[-1],
                                "trace": {"t_s": t, "p_im_target_pa": [5e4] * n, "p_im_pa": [5e4] * n,
                                          "throttle_deg": [10.0] * n, "wastegate": [0.2] * n}})
                cell.put_sweep({"sweep_id": "s0009", "attempt": 1, "kind": "eta_v", "ramp": "up",
                                "preliminary": True, "p_im_pa": [4e4 + i for i in range(n)],
                                "eta_v": [0.85] * n, "n_total": (k + 1) * n})
                time.sleep(0.1)
            page.wait_for_function("window.cellctlState.sweep.progress && "
                                   "window.cellctlState.sweep.progress.fraction > 0.9", timeout=20_000)
            page.wait_for_timeout(500)
            lengths = page.evaluate("() => { const s = window.cellctlState.sweep; return "
                                    "[s.trace.t_s.length, s.trace.p_im_pa.length, s.eta_v.up.p_im_pa.length]; }")
            assert 0 < lengths[0] <= MAX_TRACE_ROWS and lengths[1] == lengths[0], lengths
            assert 0 < lengths[2] <= MAX_ETA_POINTS, lengths
            # one document far longer than a call's argument list may be
            big = page.evaluate("""() => {
                const n = 300000, col = (v) => new Array(n).fill(v);
                handle({type: "sweep", data: {sweep_id: "s0009", attempt: 1, kind: "progress", fraction: 0.95,
                        trace: {t_s: col(1), p_im_target_pa: col(5e4), p_im_pa: col(5e4), throttle_deg: col(10),
                                wastegate: col(0.2)}}});
                return window.cellctlState.sweep.trace.t_s.length; }""")
            assert 0 < big <= MAX_TRACE_ROWS, big
    finally:
        web.stop()
        cell.close()
    assert not errors, errors
