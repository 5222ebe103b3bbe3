"""Line charts as inline SVG: a training run's curves in the browser page, drawn from its metrics rows (a vector
figure that needs no image file and no script)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from html import escape

WIDTH, HEIGHT = 560, 260
MARGIN = {"left": 56, "right": 12, "top": 14, "bottom": 36}
PALETTE = ("#d62728", "#1f77b4", "#2ca02c", "#7f7f7f", "#ff7f0e")


@dataclass(frozen=True)
class Series:
    """One curve: its name and its (x, y) points, x ascending."""

    name: str
    points: tuple[tuple[float, float], ...]


def _ticks(low: float, high: float, count: int = 5) -> list[float]:
    if high <= low:
        return [low]
    return [low + (high - low) * k / (count - 1) for k in range(count)]


def line_chart(series: Sequence[Series], x_label: str, y_label: str, y_range: tuple[float, float] | None = None) -> str:
    """An SVG document (a string) of ``series`` on shared axes; each curve is one ``<polyline>`` with
    ``data-series`` its name and one vertex per point, and the legend lists them in order. ``y_range`` fixes the
    y axis (accuracies: 0 to 1); by default it spans the points. Series without points are left out."""
    drawn = [s for s in series if s.points]
    xs = [x for s in drawn for x, _ in s.points] or [0.0, 1.0]
    ys = [y for s in drawn for _, y in s.points] or [0.0, 1.0]
    x0, x1 = min(xs), max(xs)
    y0, y1 = y_range if y_range is not None else (min(ys), max(ys))
    if x1 == x0:
        x0, x1 = x0 - 0.5, x1 + 0.5
    if y1 == y0:
        y0, y1 = y0 - 0.5, y1 + 0.5
    left, top = MARGIN["left"], MARGIN["top"]
    w, h = WIDTH - left - MARGIN["right"], HEIGHT - top - MARGIN["bottom"]

    def px(x: float, y: float) -> tuple[float, float]:
        return left + (x - x0) / (x1 - x0) * w, top + (1.0 - (y - y0) / (y1 - y0)) * h

    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" class="chart" viewBox="0 0 {WIDTH} {HEIGHT}" '
        f'width="{WIDTH}" height="{HEIGHT}" role="img" aria-label="{escape(y_label)} against {escape(x_label)}">',
        f'<rect x="{left}" y="{top}" width="{w}" height="{h}" fill="none" stroke="#999"/>',
    ]
    for t in _ticks(y0, y1):
        _, y = px(x0, t)
        out.append(f'<text x="{left - 6}" y="{y + 4:.1f}" text-anchor="end" font-size="11">{t:.3g}</text>')
    for t in _ticks(x0, x1):
        x, _ = px(t, y0)
        out.append(f'<text x="{x:.1f}" y="{top + h + 14}" text-anchor="middle" font-size="11">{t:.4g}</text>')
    out.append(
        f'<text x="{left + w / 2:.1f}" y="{HEIGHT - 4}" text-anchor="middle" font-size="12">{escape(x_label)}</text>'
    )
    out.append(
        f'<text transform="translate(12 {top + h / 2:.1f}) rotate(-90)" text-anchor="middle" '
        f'font-size="12">{escape(y_label)}</text>'
    )
    for k, s in enumerate(drawn):
        colour = PALETTE[k % len(PALETTE)]
        points = " ".join(f"{a:.1f},{b:.1f}" for a, b in (px(x, y) for x, y in s.points))
        out.append(
            f'<polyline data-series="{escape(s.name)}" fill="none" stroke="{colour}" stroke-width="1.8" '
            f'points="{points}"/>'
        )
        out.append(f'<rect x="{left + 8}" y="{top + 6 + 16 * k}" width="14" height="3" fill="{colour}"/>')
        out.append(f'<text x="{left + 26}" y="{top + 11 + 16 * k}" font-size="11">{escape(s.name)}</text>')
    out.append("</svg>")
    return "\n".join(out)


def run_charts(rows: Sequence[dict]) -> dict[str, str]:
    """The loss and accuracy charts of a run's metrics rows (:class:`factory.core.run_records.MetricsRow`), against
    the training step: ``{"loss": svg, "accuracy": svg}``; a field a row lacks (older runs) leaves its point out."""

    def curve(name: str, field: str) -> Series:
        return Series(name, tuple((float(r["step"]), float(r[field])) for r in rows if r.get(field) is not None))

    return {
        "loss": line_chart([curve("train loss", "train_loss"), curve("validation loss", "val_loss")], "step", "loss"),
        "accuracy": line_chart(
            [
                curve("validation accuracy", "val_accuracy"),
                curve("unseen objects", "val_unseen_accuracy"),
                curve("always the majority label", "val_baseline_accuracy"),
            ],
            "step",
            "accuracy",
            (0.0, 1.0),
        ),
    }
