"""Every command's --help keeps the units in square brackets (issue 13, item 5).

Rich markup (typer's default) took "[kPa]", "[s]", "[m^3]" for style tags and deleted
them: ``sim steady --help`` read "manifold pressures , start:stop:step".
"""

import re

import pytest
import typer
from typer.testing import CliRunner

from cellctl.cli import app

BRACKETED = re.compile(r"\[[^\[\]]+\]")


def _commands(cmd, path=()):
    yield path, cmd
    if hasattr(cmd, "commands"):
        for name, sub in cmd.commands.items():
            yield from _commands(sub, path + (name,))


def _squash(text: str) -> str:
    return re.sub(r"[\s│]+", " ", text)


ROOT = typer.main.get_command(app)
ALL = list(_commands(ROOT))


def test_the_cli_has_commands_with_bracketed_units():
    with_units = [p for p, c in ALL for o in c.params if BRACKETED.search(getattr(o, "help", "") or "")]
    assert len(with_units) >= 15  # the walk below really sees the options


@pytest.mark.parametrize("path", [p for p, _ in ALL], ids=lambda p: " ".join(p) or "cellctl")
def test_help_keeps_every_bracketed_unit(path):
    cmd = dict(ALL)[path]
    res = CliRunner().invoke(app, [*path, "--help"], terminal_width=100)
    assert res.exit_code == 0, res.output
    shown = _squash(res.output)
    texts = [getattr(o, "help", "") or "" for o in cmd.params] + [cmd.help or ""]
    for text in texts:
        for unit in BRACKETED.findall(text):
            assert _squash(unit) in shown, (path, unit, text)
