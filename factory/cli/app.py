"""The `factory` command group and its entry point: every command module registers itself on :data:`cli`."""

from __future__ import annotations

from typing import Any

import click

from factory import __version__
from factory.errors import FactoryError, exit_code


class FactoryGroup(click.Group):
    """The `factory` group: a :class:`factory.errors.FactoryError` from any command ends here, as ``error: …`` on
    stderr and the exit code of its kind, so that commands raise rather than print and exit themselves."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except FactoryError as exc:
            click.echo(f"error: {exc}", err=True)
            ctx.exit(exit_code(exc))


@click.group(cls=FactoryGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="factory")
def cli() -> None:
    """The grasp dataset factory: Dex-Net 2.0-style grasp datasets, locally or on a Ray cluster."""


def main() -> None:
    """Console-script entry point."""
    cli(prog_name="factory")
