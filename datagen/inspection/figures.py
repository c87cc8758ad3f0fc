"""Plain bar charts drawn with OpenCV (no plotting library): (H, W, 3) uint8 BGR images."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

WHITE, INK, GRID = (255, 255, 255), (40, 40, 40), (225, 225, 225)
BLUE, GREEN, RED, GREY, ORANGE = (
    (180, 110, 30),
    (60, 170, 60),
    (60, 60, 210),
    (150, 150, 150),
    (0, 140, 255),
)
FONT = cv2.FONT_HERSHEY_SIMPLEX


@dataclass(frozen=True)
class Series:
    """One stacked layer of a bar chart: a value per bar and its colour (BGR)."""

    name: str
    values: np.ndarray
    colour: tuple[int, int, int]


def bar_chart(
    labels: list[str],
    series: list[Series],
    title: str,
    x_label: str = "",
    y_label: str = "",
    y_max: float | None = None,
    marker: float | None = None,
    marker_label: str = "",
    size: tuple[int, int] = (720, 380),
    label_every: int = 1,
    annotations: list[str] | None = None,
) -> np.ndarray:
    """Bars (stacked over ``series``) with ``labels`` under them.

    marker : a vertical line at this position in bar units (0 = left edge of the first bar);
    annotations : a short text under each bar's label.
    """
    width, height = size
    image = np.full((height, width, 3), 255, np.uint8)
    left, right, top, bottom = 70, 20, 66, 62 if annotations is None else 80
    plot_w, plot_h = width - left - right, height - top - bottom
    totals = np.sum([s.values for s in series], axis=0) if series else np.zeros(len(labels))
    high = float(y_max if y_max is not None else max(float(np.max(totals, initial=0)), 1e-9))
    high = _nice(high) if y_max is None else high
    _text(image, title, (left, 28), 0.6, INK, 2)
    for k in range(6):
        value = high * k / 5
        y = top + plot_h - int(round(plot_h * k / 5))
        cv2.line(image, (left, y), (left + plot_w, y), GRID, 1)
        _text(image, _format(value), (8, y + 4), 0.42, INK)
    n = max(len(labels), 1)
    slot = plot_w / n
    bar = max(1, int(slot * 0.8))
    for i in range(len(labels)):
        x0 = left + int(round(i * slot + (slot - bar) / 2))
        base = 0.0
        for s in series:
            value = float(s.values[i])
            if value <= 0:
                continue
            y0 = top + plot_h - int(round(plot_h * min(base + value, high) / high))
            y1 = top + plot_h - int(round(plot_h * min(base, high) / high))
            cv2.rectangle(image, (x0, y0), (x0 + bar - 1, y1), s.colour, -1)
            base += value
        if annotations is not None and annotations[i]:
            _text(image, annotations[i], (x0, top + plot_h + 36), 0.38, INK)
        if i % label_every == 0:
            _text(image, labels[i], (x0, top + plot_h + 18), 0.4, INK)
    cv2.line(image, (left, top + plot_h), (left + plot_w, top + plot_h), INK, 1)
    cv2.line(image, (left, top), (left, top + plot_h), INK, 1)
    if marker is not None:
        x = left + int(round(marker * slot))
        cv2.line(image, (x, top), (x, top + plot_h), ORANGE, 2)
        _text(image, marker_label, (x + 5, top - 4), 0.45, ORANGE)
    _text(image, x_label, (left + plot_w // 2 - 6 * len(x_label) // 2, height - 14), 0.5, INK)
    _text(image, y_label, (8, top - 14), 0.45, INK)
    legend_x = width - right - 10
    for s in reversed(series):
        if not s.name:
            continue
        (tw, _), _ = cv2.getTextSize(s.name, FONT, 0.45, 1)
        legend_x -= tw + 28
        cv2.rectangle(image, (legend_x, 38), (legend_x + 14, 52), s.colour, -1)
        _text(image, s.name, (legend_x + 19, 50), 0.45, INK)
    return image


def histogram(
    values: np.ndarray, edges: np.ndarray, colour: tuple[int, int, int] = BLUE
) -> tuple[list[str], np.ndarray]:
    """Bar labels (each bin's left edge) and counts of ``values`` over the bins ``edges``."""
    counts, _ = np.histogram(values, bins=edges)
    return [_format(e) for e in edges[:-1]], counts.astype(np.float64)


def tile(images: list[np.ndarray], columns: int, size: tuple[int, int]) -> np.ndarray:
    """Images resized to ``size`` (w, h) on a grid of ``columns``, 4 px white between them."""
    w, h = size
    rows = -(-len(images) // columns)
    gap = 4
    grid = np.full((rows * (h + gap) - gap, columns * (w + gap) - gap, 3), 255, np.uint8)
    for k, image in enumerate(images):
        r, c = divmod(k, columns)
        grid[r * (h + gap) : r * (h + gap) + h, c * (w + gap) : c * (w + gap) + w] = cv2.resize(
            image, (w, h), interpolation=cv2.INTER_AREA
        )
    return grid


def caption(image: np.ndarray, text: str) -> np.ndarray:
    """``image`` with ``text`` on a dark band along its top, in a smaller font or on more
    lines where it would not fit the image's width."""
    out = image.copy()
    lines, scale = fit_text(text, out.shape[1] - 12)
    step = int(round(32 * scale))
    cv2.rectangle(out, (0, 0), (out.shape[1], 6 + step * len(lines)), (30, 30, 30), -1)
    for k, line in enumerate(lines):
        _text(out, line, (6, step * (k + 1)), scale, WHITE)
    return out


def fit_text(text: str, width: int, scale: float = 0.5, smallest: float = 0.4):
    """(lines, font scale): ``text`` at ``scale`` where it fits ``width`` pixels, else at a
    smaller scale down to ``smallest``, else broken at spaces into lines that fit."""

    def wide(words: str, at: float) -> int:
        return cv2.getTextSize(words, FONT, at, 1)[0][0]

    while scale > smallest and wide(text, scale) > width:
        scale = round(scale - 0.05, 2)
    lines = [""]
    for word in text.split(" "):
        joined = f"{lines[-1]} {word}".strip()
        if lines[-1] and wide(joined, scale) > width:
            lines.append(word)
        else:
            lines[-1] = joined
    return lines, scale


def _text(image, text, origin, scale, colour, thickness=1) -> None:
    cv2.putText(image, text, origin, FONT, scale, colour, thickness, cv2.LINE_AA)


def _nice(value: float) -> float:
    """The smallest of 1, 2, 2.5, 5 times a power of ten that is at least ``value``."""
    power = 10.0 ** np.floor(np.log10(value))
    for step in (1.0, 2.0, 2.5, 5.0, 10.0):
        if step * power >= value:
            return float(step * power)
    return float(10 * power)


def _format(value: float) -> str:
    if value == 0:
        return "0"
    if abs(value) >= 1000:
        return f"{value / 1000:g}k"
    return f"{value:.3g}"
