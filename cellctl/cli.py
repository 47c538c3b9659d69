"""Entry point of the ``cellctl`` command."""

from __future__ import annotations

import errno
import sys

from cellctl.cli_app import app
from cellctl.errors import user_error_types

# Importing a command module registers its commands on ``app``.
from cellctl.commands import register_all

register_all()


def main(argv: list[str] | None = None) -> None:
    try:
        app(args=argv, prog_name="cellctl")
    except user_error_types() as exc:
        print(f"cellctl: error: {exc}", file=sys.stderr)
        sys.exit(2)
    except OSError as exc:
        # a path the user gave that no file system can hold (e.g. a 100 kB file name) is
        # their mistake, whichever command looked at it first
        if exc.errno not in (errno.ENAMETOOLONG, errno.ELOOP):
            raise
        name = str(exc.filename or "")
        shown = name if len(name) <= 80 else f"{name[:40]}...{name[-20:]} ({len(name)} characters)"
        print(f"cellctl: error: {shown}: {exc.strerror}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        print("cellctl: interrupted", file=sys.stderr)
        sys.exit(130)


if __name__ == "__main__":  # pragma: no cover
    main()
