"""``cellctl console``: the operator's live web page of one cell.

A Starlette application served by uvicorn that joins the cell's zenoh network as a
client (:mod:`cellctl.console.cell_link`: every message verified with the pinned cell
key, as ``cellctl status`` does), keeps the cell's latest state, and pushes every change
to the page as server-sent events (:mod:`cellctl.console.hub`). The page
(``static/``: plain HTML, JS and CSS, no CDN) draws it; its pause / resume / skip /
abort buttons post the operator's credential to this server, which signs the command
exactly as ``cellctl pause`` does (:mod:`cellctl.console.app`). Reference:
docs/console.md.
"""

from cellctl.console.server import ConsoleServer, check_bind

__all__ = ["ConsoleServer", "check_bind"]
