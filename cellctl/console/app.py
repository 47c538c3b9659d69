"""The console's web application (Starlette): one page, its event stream, commands, figures.

Routes::

    GET  /                       the page (static/index.html with this server's CSRF token)
    GET  /static/...             its JS and CSS (shipped in the package; no CDN)
    GET  /events                 server-sent events: a snapshot, then every change (at most
                                 hub.MAX_STREAMS at once; 503 with Retry-After beyond)
    GET  /api/state              the same snapshot as JSON (tests, scripts)
    POST /api/command/<name>     pause | resume | skip | abort; JSON {"credential", "reason"},
                                 Content-Length at most 4096 bytes (413 before reading otherwise)
    GET  /figure/<sweep_id>      a sweep's report figure (PNG), from the cell's figure queryable

Why a cross-origin page cannot make the console send a command (CSRF), all checked
before the credential is even read:

* the Host header must name this machine (an IP literal, ``localhost``, the machine's
  own names or ``--allowed-host``): a DNS-rebinding page's host is refused;
* the request must carry an ``Origin`` equal to this server's own origin;
* its body must be ``application/json`` (a cross-origin form cannot send that without a
  CORS pre-flight, which this server never grants);
* it must carry the per-process token of the page (``X-Cellctl-Token``), which a page
  of another origin cannot read.

The credential is used for the one command and forgotten; it is never logged or stored.
"""

from __future__ import annotations

import asyncio
import hmac
import ipaddress
import json
import re
from importlib import resources

from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.requests import Request
from starlette.responses import HTMLResponse, JSONResponse, Response, StreamingResponse
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles

from cellctl.console.hub import MAX_STREAMS
from cellctl.status import COMMANDS

MAX_BODY_BYTES = 4096
KEEPALIVE_S = 15.0
RETRY_AFTER_S = 5
SWEEP_ID_RE = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
FIGURE_KINDS = ("hysteresis", "tracking", "actuators", "residuals")
SECURITY_HEADERS = {
    "Content-Security-Policy": "default-src 'self'; img-src 'self' data:; style-src 'self'; "
                               "script-src 'self'; connect-src 'self'; frame-ancestors 'none'; "
                               "base-uri 'none'; form-action 'none'",
    "X-Frame-Options": "DENY",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Cross-Origin-Resource-Policy": "same-origin",  # no other site embeds a figure (F10)
}


def static_dir():
    return resources.files("cellctl.console") / "static"


def host_allowed(host_header: str | None, allowed_names: set[str]) -> bool:
    """Whether a Host header names this machine (module docstring)."""
    if not host_header:
        return False
    host = host_header.strip().lower()
    if host.startswith("["):  # [v6]:port
        name = host[1:host.find("]")] if "]" in host else ""
    else:
        name = host.rsplit(":", 1)[0] if host.count(":") == 1 else host
    try:
        ipaddress.ip_address(name)
        return True  # an IP literal cannot be a rebound DNS name
    except ValueError:
        pass
    return name == "localhost" or name in allowed_names


def refuse(status: int, message: str) -> JSONResponse:
    return JSONResponse({"ok": False, "error": message}, status_code=status, headers=SECURITY_HEADERS)


async def read_small_body(request: Request, limit: int = MAX_BODY_BYTES) -> bytes | None:
    """The request's body, or None without reading it when it is not announced as at most
    ``limit`` bytes (no Content-Length, a larger one, chunked): nothing big is ever buffered.
    Reads at most ``limit`` bytes even from a client that sends more than it announced."""
    length = request.headers.get("content-length", "")
    if "transfer-encoding" in request.headers or not length.isdigit() or int(length) > limit:
        return None
    body = bytearray()
    async for chunk in request.stream():
        body += chunk
        if len(body) > limit:
            return None
    return bytes(body)


def same_origin(request: Request) -> str | None:
    """None if the request comes from this server's own page, else why not."""
    origin = request.headers.get("origin")
    host = request.headers.get("host", "")
    own = f"{request.url.scheme}://{host}"
    if origin is None:
        return "no Origin header (commands are accepted from the console's own page only)"
    if origin != own:
        return f"cross-origin request from {origin[:80]} refused"
    site = request.headers.get("sec-fetch-site")
    if site is not None and site != "same-origin":
        return f"cross-site request refused (Sec-Fetch-Site: {site[:20]})"
    return None


def not_cross_site(request: Request) -> str | None:
    """None unless another site's page made the browser send this read (finding F10).

    A page elsewhere cannot read the answers, but each ``<img>`` of a figure or
    ``EventSource`` would still make the console query the cell or hold a stream open.
    Browsers say where a request comes from in ``Sec-Fetch-Site`` (``none``: typed or
    bookmarked) and, for cross-origin fetches, ``Origin``."""
    site = request.headers.get("sec-fetch-site")
    if site is not None and site not in ("same-origin", "none"):
        return f"cross-site request refused (Sec-Fetch-Site: {site[:20]})"
    origin = request.headers.get("origin")
    if origin is not None and origin != f"{request.url.scheme}://{request.headers.get('host', '')}":
        return f"cross-origin request from {origin[:80]} refused"
    return None


def create_app(link, token: str, allowed_names: set[str] | None = None) -> Starlette:
    """The console application.

    Parameters
    ----------
    link : cellctl.console.cell_link.CellLink
        The zenoh side: state, hub, commands, figures.
    token : str
        This process's CSRF token, written into the page.
    allowed_names : set of str
        Host names besides IP literals and ``localhost`` that name this machine.
    """
    names = {n.lower() for n in (allowed_names or set())}
    page_template = (static_dir() / "index.html").read_text()

    async def index(request: Request) -> Response:
        page = page_template.replace("{{TOKEN}}", token).replace("{{CELL}}", _html(link.cell_id))
        return HTMLResponse(page, headers={**SECURITY_HEADERS, "Cache-Control": "no-store"})

    async def events(request: Request) -> Response:
        why = not_cross_site(request)
        if why is not None:
            return refuse(403, why)
        q = link.hub.subscribe()
        if q is None:  # each stream costs a queue and a task: a cap, not one per local process
            return Response(f"busy: {MAX_STREAMS} event streams are open; retry later\n", status_code=503,
                            media_type="text/plain", headers={"Retry-After": str(RETRY_AFTER_S)})

        async def stream():
            try:
                yield "retry: 2000\n\n"
                while True:
                    try:
                        msg = await asyncio.wait_for(q.get(), KEEPALIVE_S)
                    except asyncio.TimeoutError:
                        yield ": keep-alive\n\n"
                        continue
                    if msg is None:
                        break
                    yield f"data: {msg}\n\n"
            finally:
                link.hub.unsubscribe(q)
        return StreamingResponse(stream(), media_type="text/event-stream",
                                 headers={**SECURITY_HEADERS, "Cache-Control": "no-store", "X-Accel-Buffering": "no"})

    async def state(request: Request) -> Response:
        why = not_cross_site(request)
        if why is not None:
            return refuse(403, why)
        return JSONResponse(link.snapshot(), headers={**SECURITY_HEADERS, "Cache-Control": "no-store"})

    async def command(request: Request) -> Response:
        name = request.path_params["name"]
        if name not in COMMANDS:
            return refuse(404, f"unknown command {name!r}; one of {', '.join(COMMANDS)}")
        why = same_origin(request)
        if why is not None:
            return refuse(403, why)
        if request.headers.get("content-type", "").split(";")[0].strip() != "application/json":
            return refuse(415, "a command is a JSON body (Content-Type: application/json)")
        if not hmac.compare_digest(request.headers.get("x-cellctl-token", ""), token):
            return refuse(403, "missing or wrong console token (reload the page)")
        body = await read_small_body(request)
        if body is None:
            return refuse(413, f"a command needs a Content-Length of at most {MAX_BODY_BYTES} bytes")
        try:
            msg = json.loads(body)
        except ValueError:
            return refuse(400, "malformed JSON")
        if not isinstance(msg, dict) or not isinstance(msg.get("credential"), str) or not msg["credential"]:
            return refuse(400, "the cell's credential is required")
        reason = msg.get("reason")
        if reason is not None and not isinstance(reason, str):
            return refuse(400, "reason must be a string")
        reason = (reason or "").strip()[:200] or "operator console"
        ok, reply = await run_in_threadpool(link.command, name, msg["credential"], reason)
        return JSONResponse({"ok": ok, "command": name, **{k: v for k, v in reply.items() if k != "ok"}},
                            headers=SECURITY_HEADERS)

    async def figure(request: Request) -> Response:
        why = not_cross_site(request)
        if why is not None:
            return refuse(403, why)
        sweep_id = request.path_params["sweep_id"]
        kind = request.query_params.get("kind", FIGURE_KINDS[0])
        if not SWEEP_ID_RE.match(sweep_id):
            return Response("not a sweep id\n", status_code=400, media_type="text/plain")
        if kind not in FIGURE_KINDS:
            return Response(f"kind: one of {', '.join(FIGURE_KINDS)}\n", status_code=400, media_type="text/plain")
        ok, body = await run_in_threadpool(link.figure, sweep_id, kind)
        if ok and isinstance(body, bytes) and body.startswith(b"\x89PNG"):
            return Response(body, media_type="image/png", headers={**SECURITY_HEADERS, "Cache-Control": "no-store"})
        err = body.get("error") if isinstance(body, dict) else "not a PNG"
        return Response(f"{sweep_id}: {err}\n", status_code=404, media_type="text/plain")

    app = Starlette(routes=[
        Route("/", index),
        Route("/favicon.ico", lambda request: Response(status_code=204)),
        Route("/events", events),
        Route("/api/state", state),
        Route("/api/command/{name}", command, methods=["POST"]),
        Route("/figure/{sweep_id}", figure),
        Mount("/static", StaticFiles(directory=str(static_dir())), name="static"),
    ])
    return HostCheck(app, names)


class HostCheck:
    """ASGI middleware: every request's Host must name this machine (DNS rebinding)."""

    def __init__(self, app, names: set[str]):
        self.app = app
        self.names = names

    async def __call__(self, scope, receive, send):
        if scope["type"] == "http":
            host = dict(scope.get("headers") or []).get(b"host", b"").decode("latin-1")
            if not host_allowed(host, self.names):
                resp = refuse(421, f"host {host[:80]!r} is not this console "
                                   "(start it with --allowed-host NAME to use that name)")
                await resp(scope, receive, send)
                return
        await self.app(scope, receive, send)


def _html(text: str) -> str:
    import html

    return html.escape(str(text), quote=True)
