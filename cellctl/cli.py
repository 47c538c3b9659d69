"""Entry point of the ``cellctl`` command."""

from __future__ import annotations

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
    except KeyboardInterrupt:
        print("cellctl: interrupted", file=sys.stderr)
        sys.exit(130)


if __name__ == "__main__":  # pragma: no cover
    main()
