"""The `factory` command group and its entry point: every command module registers itself on :data:`cli`."""

from __future__ import annotations

import errno
from typing import Any

import click

from factory import __version__
from factory.core import stopping
from factory.core.errors import FactoryError, Interrupted, StorageError, exit_code

# What a filesystem answers when it cannot take a write: full, over quota, read-only, not permitted, failing.
STORAGE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EIO}
# botocore's exceptions for missing or unusable credentials (botocore.exceptions; not imported: an optional extra).
CREDENTIAL_ERRORS = {"NoCredentialsError", "PartialCredentialsError", "CredentialRetrievalError"}
# The parameters that name where a command writes, in the order a message prefers them.
OUTPUT_PARAMS = ("out", "dataset_dir", "train_out", "dataset")


class FactoryCommand(click.Command):
    """A `factory` command: an OSError of :data:`STORAGE_ERRNOS` from it (disk full during a merge, a read-only
    run folder) becomes a :class:`factory.core.errors.StorageError` naming the file, or else the command's output, and
    the cause. Every writer builds under a temporary name and removes it on failure, so nothing partial stays."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except OSError as exc:
            if exc.errno not in STORAGE_ERRNOS:
                raise
            raise StorageError(_where(ctx, exc.filename), exc.strerror or str(exc)) from exc
        except Exception as exc:
            # botocore's credential errors are not OSErrors; s3fs lets them through from any call.
            if type(exc).__name__ not in CREDENTIAL_ERRORS or not type(exc).__module__.startswith("botocore"):
                raise
            raise StorageError(
                _where(ctx, None),
                f"no credentials for the object store ({exc}): set AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY, "
                "AWS_PROFILE, or a role (deploy/README.md, Storage and credentials)",
            ) from None


def _where(ctx: click.Context, filename: str | None) -> str:
    """What a storage failure names: the file, else the command's output (or the location it reads)."""
    params = ctx.params
    found = next((str(params[k]) for k in (*OUTPUT_PARAMS, "uri") if params.get(k)), None)
    return filename or found or "the output"


class FactoryGroup(click.Group):
    """The `factory` group: a :class:`factory.core.errors.FactoryError` from any command ends here, as ``error: …`` on
    stderr and the exit code of its kind, so that commands raise rather than print and exit themselves."""

    command_class = FactoryCommand

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except Interrupted as exc:
            click.echo(f"error: {exc}", err=True)
            ctx.exit(stopping.stop_exit_code())
        except FactoryError as exc:
            click.echo(f"error: {exc}", err=True)
            ctx.exit(exit_code(exc))
        except KeyboardInterrupt:  # a command without a resume message of its own: it cleaned up on the way out
            click.echo(f"\nstopped: interrupted ({stopping.stopped_by()})", err=True)
            ctx.exit(stopping.stop_exit_code())


@click.group(cls=FactoryGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="factory")
def cli() -> None:
    """The grasp dataset factory: Dex-Net 2.0-style grasp datasets, locally or on a Ray cluster."""


def main() -> None:
    """Console-script entry point: SIGTERM is handled as Ctrl-C (:mod:`factory.core.stopping`)."""
    stopping.install()
    cli(prog_name="factory")
