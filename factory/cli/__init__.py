"""The `factory` command line, one module per command group: specs, objects, generation, datasets, training.

Exit codes (:mod:`factory.core.errors`): 0 success; 1 refused (the output or the data does not allow it: a failed
audit, failed tasks, a config mismatch); 2 a usage error; 3 bad input (an invalid spec, a damaged file); 4 not
found; 5 unavailable (no Ray cluster at the address); 130 interrupted.
"""

from factory.core import numerics

# Before anything imports numpy: every command computes (previews, catalogs, audit's regeneration) the way the
# job's workers do, on any CPU.
numerics.apply()

from factory.cli import browse, datasets, generation, objects, planning, specs, training  # noqa: E402
from factory.cli.app import cli, main  # noqa: E402

__all__ = ["browse", "cli", "datasets", "generation", "main", "objects", "planning", "specs", "training"]
