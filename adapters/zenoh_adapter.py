"""ZenohAdapter: a cell reached over zenoh (keys and payloads: :mod:`adapters.zenoh_protocol`).

The adapter connects to the cell's endpoint and listens nowhere (peer mode, no
multicast scouting: :func:`adapters.zenoh_session.open_session`). On open it asks
``io/info`` for the channel list and the engine's metadata (retrying until
``open_timeout_s``, so the gateway may still be starting), optionally resets a
simulated cell, and waits for the first measurement.

Timing, as for CAN: ``pace="max"`` is lock-step (``wait_next()`` sends the command
and waits for the measurement that echoes its ``seq``, at most ``reply_timeout_s``);
``"realtime"`` / ``"x<N>"`` sends the command once per period at wall-clock
deadlines and reads whatever arrived. A channel not refreshed for ``stale_timeout_s``
(control periods in lock-step, wall time x pace otherwise) reads NaN, flagged stale.
"""

from __future__ import annotations

import json
import math
import threading
import time
from typing import Any, Mapping, Sequence

from adapters.base import (ActuatorCommand, AdapterConfigError, AdapterError, CellAdapter, Health, LinkError,
                           SafeState, first_round_trip)
from adapters.pacing import Pacer
from adapters.zenoh_protocol import (ENCODING, Keys, ProtocolError, channels_crc, check_cell_id, decode_meas,
                                     encode_command, to_json_dict)
from adapters.zenoh_session import DEFAULT_GATEWAY_ENDPOINT, make_config


def open_connecting_session(connect: Sequence[str]):
    """The safe session of :mod:`adapters.zenoh_session` (peer, no multicast, listen nowhere), with
    ``scouting/delay = 0``: by default a peer waits 500 ms at open for gossip-scouted peers,
    which this adapter never needs (it talks to the endpoint it was given)."""
    import zenoh

    conf = make_config(connect=connect)
    conf.insert_json5("scouting/delay", "0")
    return zenoh.open(conf)


class ZenohAdapter(CellAdapter):
    """The cell ``cell/<cell_id>/io/...`` over zenoh.

    Parameters
    ----------
    cell_id : the cell's id.
    connect : endpoints of the cell (default the simulated-engine gateway, tcp/127.0.0.1:7448).
    endpoint : one endpoint, instead of ``connect``.
    pace : ``"max"`` (lock-step) | ``"realtime"`` | ``"x<N>"``.
    reset : simulated cells only: re-settle the engine there on open
        (``{"speed_rpm": ..., "p_im_pa": ...}``) and clear its faults.
    stale_timeout_s, reply_timeout_s, open_timeout_s : as for CanAdapter.
    metadata : extra recording metadata, merged over the cell's.
    """

    kind = "zenoh"

    def __init__(self, cell_id: str = "sim", connect: Sequence[str] | str = (DEFAULT_GATEWAY_ENDPOINT,),
                 pace: str | float = "max", control_period_s: float = 0.01, stale_timeout_s: float = 0.1,
                 reply_timeout_s: float = 1.0, open_timeout_s: float = 10.0, reset: Mapping[str, Any] | None = None,
                 metadata: Mapping[str, Any] | None = None, freeze_timeout_s: float | None = 0.5,
                 safe: SafeState | None = None, endpoint: str | None = None) -> None:
        super().__init__(control_period_s=control_period_s, freeze_timeout_s=freeze_timeout_s, safe=safe)
        if endpoint is not None:  # the one-endpoint spelling of `connect`
            connect = [endpoint]
        try:
            check_cell_id(cell_id)
        except ValueError as exc:
            raise AdapterConfigError(str(exc)) from None
        self.keys = Keys(cell_id)
        self.connect = [connect] if isinstance(connect, str) else list(connect)
        if not self.connect:
            raise AdapterConfigError("zenoh adapter needs at least one endpoint to connect to")
        self._pacer = Pacer(pace, self.control_period_s)
        self.lockstep = self._pacer.is_max
        self.stale_timeout_s = float(stale_timeout_s)
        self._stale_periods = max(1, math.ceil(self.stale_timeout_s / self.control_period_s - 1e-9))
        self.reply_timeout_s = float(reply_timeout_s)
        self.open_timeout_s = float(open_timeout_s)
        self._reset = dict(reset) if reset is not None else None
        self._user_meta = dict(metadata or {})
        self._cond = threading.Condition()
        self._session = None

    # ---- lifecycle -------------------------------------------------------------------------------
    def _open(self) -> None:
        self._counters = {k: 0 for k in ("tx_commands", "rx_samples", "malformed", "reply_timeouts", "stale_samples")}
        self._sample = None
        self._sample_period = -1
        self._sample_wall = 0.0
        self._seq = 0
        self._mode = "HOLD"
        self._cmd: ActuatorCommand | None = None
        self._undelivered = False
        self._period = 0
        self._session = open_connecting_session(self.connect)
        try:
            info = self._query_info(self.open_timeout_s)
            if info.get("encoding") != ENCODING:
                raise LinkError(f"cell {self.keys.cell_id} speaks {info.get('encoding')!r}, not {ENCODING}")
            self.channels = tuple(info["channels"])
            self._crc = channels_crc(self.channels)
            self._info = info
            self._sub = self._session.declare_subscriber(self.keys.meas, self._on_meas)
            self._pub = self._session.declare_publisher(self.keys.cmd)
            if self._reset is not None:
                self._request(self.keys.reset, self._reset, "reset")
            else:  # one more round trip, so our declarations have reached the cell
                self._info = self._query_info(self.open_timeout_s)
            if not self._first_exchange(self.open_timeout_s):
                raise LinkError(f"cell {self.keys.cell_id} at {', '.join(self.connect)} answered io/info but "
                                f"sent no measurement within {self.open_timeout_s:g} s")
        except BaseException:
            self._session.close()
            self._session = None
            raise
        self._pacer.start()

    def _query_info(self, timeout_s: float) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while True:
            for reply in self._session.get(self.keys.info, timeout=min(1.0, timeout_s)):
                if reply.ok is not None:
                    try:
                        return json.loads(reply.ok.payload.to_bytes())
                    except ValueError:
                        raise LinkError(f"cell {self.keys.cell_id}: io/info is not JSON") from None
            if time.monotonic() >= deadline:
                raise LinkError(f"no zenoh cell {self.keys.prefix} answered at {', '.join(self.connect)} within "
                                f"{timeout_s:g} s: is `cellctl sim-gateway` (or the cell) running there?")
            time.sleep(0.05)

    def _request(self, key: str, body: Mapping[str, Any], what: str) -> None:
        replies = list(self._session.get(key, payload=json.dumps(body).encode(), timeout=self.reply_timeout_s * 5))
        if not replies:
            raise AdapterError(f"cell {self.keys.cell_id}: no reply to {what} (not a simulated cell?)")
        reply = replies[0]
        if reply.ok is None:
            raise AdapterError(f"cell {self.keys.cell_id}: {reply.err.payload.to_string()}")

    def _close(self) -> None:
        try:
            if self._undelivered:
                self._exchange(min(self.reply_timeout_s, 0.5)) if self.lockstep else self._send()
                if not self.lockstep:
                    time.sleep(0.05)  # let the put leave before the session goes
        finally:
            self._session.close()
            self._session = None

    # ---- simulated cells ---------------------------------------------------------------------------
    def inject(self, fault: Any) -> None:
        """Pass a fault spec to a simulated cell (``io/sim/inject``); AdapterError if refused."""
        self._require_open()
        self._request(self.keys.inject, to_json_dict(fault), "inject")

    def info(self) -> dict[str, Any]:
        """A fresh ``io/info`` snapshot of the cell."""
        self._require_open()
        return self._query_info(self.reply_timeout_s)

    # ---- transmit / receive -------------------------------------------------------------------------
    def _apply(self, cmd: ActuatorCommand, safe: bool) -> None:
        with self._cond:
            self._cmd, self._mode, self._undelivered = cmd, ("SAFE" if safe else "RUN"), True

    def _send(self) -> int:
        with self._cond:
            self._seq += 1
            seq, cmd, mode = self._seq, self._cmd, self._mode
            self._undelivered = False
        self._pub.put(encode_command(seq, mode, cmd.as_dict() if cmd else {}))
        self._counters["tx_commands"] += 1
        return seq

    def _first_exchange(self, timeout_s: float) -> bool:
        """The first round trip (:func:`adapters.base.first_round_trip`); tries before the
        first answer are not counted as reply timeouts."""
        if not first_round_trip(self._exchange, timeout_s):
            return False
        with self._cond:
            self._counters["reply_timeouts"] = 0
        return True

    def _exchange(self, timeout_s: float) -> bool:
        seq = self._send()
        with self._cond:
            ok = self._cond.wait_for(lambda: self._sample is not None and self._sample.seq_echo == seq,
                                     timeout=timeout_s)
            if not ok:
                self._counters["reply_timeouts"] += 1
        return ok

    def _on_meas(self, sample: Any) -> None:
        try:
            meas = decode_meas(sample.payload.to_bytes(), self.channels, self._crc)
        except ProtocolError:
            with self._cond:
                self._counters["malformed"] += 1
            return
        with self._cond:
            self._counters["rx_samples"] += 1
            last = self._sample
            if last is not None and meas.step == last.step and meas.time_s == last.time_s:
                self._counters["stale_samples"] += 1  # the same sample again
                return
            self._sample, self._sample_period, self._sample_wall = meas, self._period, time.monotonic()
            self._cond.notify_all()

    # ---- the control loop -------------------------------------------------------------------------------
    def _wait_next(self) -> None:
        if self.lockstep:
            self._exchange(self.reply_timeout_s)
        else:
            self._pacer.tick()
            self._send()
        with self._cond:
            self._period += 1

    def _fresh(self) -> bool:
        if self._sample is None:
            return False
        if self.lockstep:
            return self._period - self._sample_period <= self._stale_periods
        return (time.monotonic() - self._sample_wall) * self._pacer.factor <= self.stale_timeout_s

    def _read(self) -> tuple[float, dict[str, float]]:
        with self._cond:
            s, fresh = self._sample, self._fresh()
            if s is None:
                return math.nan, {c: math.nan for c in self.channels}
            values = dict(s.values) if fresh else {c: math.nan for c in self.channels}
            t = s.time_s
            if not fresh:
                t += ((self._period - self._sample_period) * self.control_period_s if self.lockstep
                      else (time.monotonic() - self._sample_wall) * self._pacer.factor)
        return t, values

    def _health(self) -> Health:
        m = self.read()
        with self._cond:
            link = self._fresh()
            state = self._sample.state.lower() if self._sample else "unknown"
            counters = dict(self._counters)
        faults = []
        if not link:
            faults.append(f"link: no measurement from {self.keys.prefix} within the stale timeout")
        if m.stale:
            faults.append(f"stale data: {', '.join(m.stale)}")
        return Health(link_ok=link, stale=m.stale, faults=tuple(faults), counters=counters, time_s=m.time_s,
                      cell_state=state)

    def _metadata(self) -> Mapping[str, Any]:
        meta = dict(self._info.get("metadata", {})) if getattr(self, "_info", None) else {}
        meta.update({"adapter": "zenoh", "control_period_s": self.control_period_s, "zenoh_cell": self.keys.prefix,
                     "zenoh_connect": list(self.connect)})
        meta.setdefault("producer", "zenoh")
        meta.update(self._user_meta)
        return meta

    @property
    def counters(self) -> dict[str, int]:
        with self._cond:
            return dict(self._counters)
