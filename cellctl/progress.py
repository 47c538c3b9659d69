"""Progress display of a running campaign (rich): one bar, the current sweep, notable events.

With ``over_zenoh`` the display is a real operator client: it reads the daemon's
status queryable and subscribes to its events and sweep documents over zenoh, exactly
as ``cellctl status --watch`` on another machine would; otherwise it reads the daemon
in-process and subscribes to its document bus. The current sweep's line (phase, how
far, the live eta_v points so far) comes from the sweep documents
(:mod:`cellctl.documents`), the campaign's bar from the status snapshot.
"""

from __future__ import annotations

import threading
import time

_SHOWN = {"sweep_recorded", "sweep_analysed", "sweep_failed", "sweep_discarded", "sweep_skipped",
          "suspender", "limit_trip", "quality_rerun", "analysis_failed", "recovery", "command",
          "command_refused", "report"}


def describe_event(kind: str, message: str, data: dict) -> str | None:
    """One display line for an event, or None to keep the display calm."""
    if kind == "state":
        to = data.get("to")
        return f"[yellow]{message}[/yellow]" if to in ("paused", "stopping", "failed") or \
            message.startswith("resumed") else None
    if kind not in _SHOWN:
        return None
    if kind == "limit_trip" and data.get("reaction") == "warn":
        return None
    if kind == "suspender" and data.get("transition") not in ("tripped", "released"):
        return None
    if kind == "sweep_analysed":
        s = data.get("summary") or {}
        figs = []
        if s.get("observer_dra_rmse_pct") is not None:
            figs.append(f"observer DRA RMSE {s['observer_dra_rmse_pct']:.2f} % / MAE "
                        f"{s['observer_dra_mae_pct']:.2f} %")
        if s.get("hysteresis_rms_pct") is not None:
            figs.append(f"hysteresis {s['hysteresis_rms_pct']:.2f} %")
        return f"[green]{message}[/green]" + (f": {', '.join(figs)}" if figs else "")
    if kind in ("sweep_failed", "analysis_failed", "limit_trip"):
        return f"[red]{message}[/red]"
    return message


class CampaignProgress:
    def __init__(self, daemon, console, enabled: bool = True, over_zenoh: bool = False,
                 period_s: float = 0.5):
        self.daemon = daemon
        self.console = console
        self.enabled = enabled
        self.over_zenoh = over_zenoh
        self.period_s = period_s
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._progress = None
        self._task = None
        self._session = None
        self._client = None
        self._sub = None
        self._prev_hook = None
        self.zenoh_status_replies = 0
        self._doc_sub = None
        self._unsubscribe_docs = None
        self.sweep: dict = {}  # the current attempt as its documents tell it

    def __enter__(self) -> "CampaignProgress":
        if not self.enabled:
            return self
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        self._progress = Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                                  TextColumn("{task.percentage:>5.1f} %"), TimeElapsedColumn(),
                                  TextColumn("{task.fields[info]}"), console=self.console)
        self._task = self._progress.add_task("starting", total=100.0, info="")
        self._progress.start()
        if not self.over_zenoh:
            self._prev_hook = self.daemon.on_update
            self.daemon.on_update = self._on_event
            self._unsubscribe_docs = self.daemon.documents.subscribe(lambda d: self.on_document(d.to_dict()))
        self._thread = threading.Thread(target=self._loop, name="progress", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        if not self.enabled:
            return
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        self._refresh()
        self._progress.stop()
        if self._prev_hook is not None:
            self.daemon.on_update = self._prev_hook
        if self._unsubscribe_docs is not None:
            self._unsubscribe_docs()
        for sub in (self._sub, self._doc_sub):
            if sub is not None:
                try:
                    sub.undeclare()
                except Exception:
                    pass
        if self._session is not None:
            self._session.close()

    def _on_event(self, kind: str, message: str, data: dict) -> None:
        line = describe_event(kind, message, data or {})
        if line and self._progress is not None:
            self._progress.console.print(line)

    def on_document(self, doc: dict) -> None:
        """A sweep document (``to_dict()`` form, in-process or from zenoh)."""
        kind = doc.get("kind")
        if kind == "start":
            self.sweep = {"sweep_id": doc.get("sweep_id"), "attempt": doc.get("attempt"), "phase": "starting",
                          "fraction": 0.0, "eta_points": 0}
        elif kind == "progress" and doc.get("sweep_id") == self.sweep.get("sweep_id"):
            self.sweep.update(phase=doc.get("phase"), fraction=float(doc.get("fraction") or 0.0))
        elif kind == "eta_v" and doc.get("sweep_id") == self.sweep.get("sweep_id"):
            self.sweep["eta_points"] = int(doc.get("n_total") or 0)
        elif kind == "stop":
            self.sweep = {}

    def _connect(self) -> None:
        from adapters.zenoh_session import open_session
        from cellctl.daemon import connect_endpoint
        from cellctl.status import CellClient

        if self.daemon.status is None:
            return  # the daemon is not serving yet
        self._session = open_session(connect=[connect_endpoint(self.daemon.listen[0])],
                                     tls=self.daemon.tls_files("cell"))
        self._client = CellClient(self._session, self.daemon.campaign.cell_id, timeout_s=2.0,
                                  cell_key=self.daemon.identity.public_b64)
        self._sub = self._client.subscribe(
            "events", lambda ev: self._on_event(ev.get("kind", ""), ev.get("message", ""),
                                                ev.get("data") or {}))
        self._doc_sub = self._client.subscribe("sweep/*", self.on_document)

    def _status(self) -> dict | None:
        if not self.over_zenoh:
            return self.daemon.snapshot() if self.daemon.executor is not None else None
        if self._client is None:
            self._connect()
            if self._client is None:
                return None
        st = self._client.status()
        if st is not None:
            self.zenoh_status_replies += 1
        return st

    def _refresh(self) -> None:
        try:
            st = self._status()
        except Exception:  # the daemon is shutting down
            return
        if not st:
            return
        desc = f"{st.get('state')} " + (self.sweep_line() or f"({st.get('phase')})")
        c = st.get("counts", {})
        info = f"{c.get('analysed', 0)} analysed, {c.get('recorded', 0)} waiting, " \
               f"{c.get('pending', 0) + c.get('running', 0)} to run"
        if c.get("failed"):
            info += f", {c['failed']} failed"
        if st.get("pause_reasons"):
            info += " | paused: " + "; ".join(st["pause_reasons"])
        self._progress.update(self._task, completed=float(st.get("progress_pct") or 0.0),
                              description=desc, info=info)

    def sweep_line(self) -> str:
        """The current sweep as its documents tell it, '' between sweeps."""
        sw = self.sweep
        if not sw.get("sweep_id"):
            return ""
        line = f"{sw['sweep_id']} ({sw.get('phase')} {100.0 * sw.get('fraction', 0.0):.0f} %"
        if sw.get("eta_points"):
            line += f", live eta_v {sw['eta_points']} pts"
        return line + ")"

    def _loop(self) -> None:
        while not self._stop.wait(self.period_s):
            self._refresh()
            time.sleep(0)
