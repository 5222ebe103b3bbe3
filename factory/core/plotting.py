"""matplotlib without a display, and figures saved as PNG atomically."""

from __future__ import annotations

import io
from pathlib import Path

from factory.core.storage import write_file_atomic


def pyplot():
    """matplotlib.pyplot on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: Path) -> None:
    """Write ``fig`` to ``path`` as a PNG (atomically) and close it."""
    buffer = io.BytesIO()
    try:
        fig.savefig(buffer, format="png", dpi=100)
    finally:
        import matplotlib.pyplot as plt

        plt.close(fig)
    write_file_atomic(path, buffer.getvalue())
