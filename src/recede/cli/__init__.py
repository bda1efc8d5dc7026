"""The ``recede`` command line: the only place that parses arguments or reads config files."""

from __future__ import annotations

import click

from recede.cli._eval import eval_cmd
from recede.cli._plan import plan
from recede.cli._train import train

__all__ = ["main", "cli"]


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="recede")
def cli() -> None:
    """recede: planning in the latent space of world models."""


cli.add_command(plan)
cli.add_command(train)
cli.add_command(eval_cmd)


def main() -> None:
    """Entry point of the ``recede`` script."""
    cli()

from recede.cli._train_tdmpc2 import tdmpc2 as _tdmpc2  # noqa: E402

train.add_command(_tdmpc2)

from recede.cli._train_planet import planet as _planet  # noqa: E402

train.add_command(_planet)

from recede.cli._muzero import play as _play  # noqa: E402

cli.add_command(_play)

from recede.cli._report import report as _report  # noqa: E402
from recede.cli._sweep import sweep as _sweep  # noqa: E402

cli.add_command(_sweep)
cli.add_command(_report)
