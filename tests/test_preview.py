"""`factory preview` writes a picture of an object's poses, grasps and grasp images."""

from __future__ import annotations

from pathlib import Path

from click.testing import CliRunner
from PIL import Image

from factory.cli import cli
from factory.core.errors import EXIT_NOT_FOUND
from factory.generation.preview import COLLIDING, POSITIVE, WEAK


def test_preview_writes_a_png_with_grasps_drawn(tmp_path: Path) -> None:
    out = tmp_path / "p.png"
    result = CliRunner().invoke(cli, ["preview", "smoke", "--object", "p00001", "--out", str(out), "--poses", "2"])
    assert result.exit_code == 0, result.output
    image = Image.open(out).convert("RGB")
    assert image.width > 600 and image.height > 400
    colours = {c for _, c in image.getcolors(maxcolors=1 << 20)}
    assert colours & {POSITIVE, WEAK, COLLIDING}  # grasps are drawn in their label colours
    assert not list(tmp_path.glob("*partial*"))


def test_preview_unknown_object_is_refused(tmp_path: Path) -> None:
    result = CliRunner().invoke(cli, ["preview", "smoke", "--object", "nope", "--out", str(tmp_path / "p.png")])
    assert result.exit_code == EXIT_NOT_FOUND
    assert "no object 'nope'" in result.output
    assert not (tmp_path / "p.png").exists()
