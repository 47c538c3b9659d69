"""The typer application objects. Command modules in ``cellctl.commands`` attach to them.

Heavy imports (numba, zenoh, asammdf) belong inside command functions, so that
``cellctl --help`` stays fast.
"""

from __future__ import annotations

import typer

# Help texts are plain text: units are written in square brackets ("[kPa]", "[m^3]"),
# which Rich markup (typer's default) takes for style tags and deletes. Every Typer of
# the CLI, sub-apps included (they do not inherit it), is built with this.
HELP_MARKUP = None

app = typer.Typer(
    name="cellctl",
    help="Test-cell automation for rapid observer-assisted dual-ramp eta_v characterisation.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    rich_markup_mode=HELP_MARKUP,
)

sim_app = typer.Typer(help="The simulated engine.", no_args_is_help=True, rich_markup_mode=HELP_MARKUP)
app.add_typer(sim_app, name="sim")

bench_app = typer.Typer(help="Benchmarks: speed of the simulator, the analysis and the daemon.",
                        rich_markup_mode=HELP_MARKUP)
app.add_typer(bench_app, name="bench")
