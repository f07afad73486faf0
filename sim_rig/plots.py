"""Figures like the thesis': PV with set-point, controller/compensated output, stem position.

Cheap to draw (``sim-rig study --table`` draws 13 grids of 8 panels; issue 26):

* a trace is drawn as its **envelope**, the first and last extreme (min, max) of each bin of
  samples, :data:`BINS_PER_PX` bins per pixel column of its panel (:func:`envelope`): each pixel
  column spans the same values as with every sample, so the picture is the same, with a few
  hundred points per line instead of up to 16,500;
* a :class:`GridFigure` is built once, with the layout ``tight_layout`` gives it (as constants:
  :data:`GRID_TOP_IN` etc.), and re-used for every grid of a table. Its
  background (axes, ticks, labels, grid, panel titles: most of the cost of a drawing) is drawn
  once per set of panel titles and x-limits and kept (matplotlib's blitting); each grid then
  draws only its lines and its title over a copy of it, in the order a full drawing uses (PV,
  SP, the switch line, then the stem on the right axis), and the pixels are written as PNG.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from plc_runtime.blocks.params import Array

from .loop import Traces

#: envelope bins per pixel column of a panel (2: no pixel column sees fewer than 2 bins)
BINS_PER_PX = 2
#: matplotlib's default autoscale margin (5 % each side): the limits drawn before
X_MARGIN = 0.05
GRID_DPI = 90
GRID_COLS = 4
#: the grid's layout: what ``tight_layout`` computes for it (measured for 1-3 rows of 4 panels:
#: the same margins, as the fonts, the tick labels and the fixed y-limits set them), applied
#: directly, so no drawing is spent on it. Left/right: fractions of the 16 in width; top,
#: bottom and the gap between rows: inches.
GRID_LEFT, GRID_RIGHT, GRID_WSPACE = 0.0387, 0.9679, 0.3301
GRID_TOP_IN, GRID_BOTTOM_IN, GRID_GAP_IN = 0.672, 0.386, 0.592


def _pyplot() -> Any:
    """matplotlib's pyplot on the Agg backend, imported when a figure is drawn (it costs about
    a second to import: no command that draws nothing pays it)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def envelope(t: Array, y: Array, bins: int) -> tuple[Array, Array]:
    """``(t, y)`` reduced to ``bins`` equal bins of samples, two points each: the bin's first
    and last extreme (its min and max, in time order), at their own times; the remainder past
    the last whole bin is kept as it is. Unchanged if a bin would hold fewer than 4 samples."""
    n = y.size
    per = n // max(int(bins), 1)
    if per < 4:
        return t, y
    m = (n // per) * per
    yb, tb = y[:m].reshape(-1, per), t[:m].reshape(-1, per)
    lo, hi = yb.argmin(axis=1), yb.argmax(axis=1)
    idx = np.stack([np.minimum(lo, hi), np.maximum(lo, hi)], axis=1)
    rows = np.arange(yb.shape[0])[:, None]
    return (
        np.concatenate([tb[rows, idx].ravel(), t[m:]]),
        np.concatenate([yb[rows, idx].ravel(), y[m:]]),
    )


def _bins(fig: Any, dpi: float, cols: int = 1) -> int:
    """Envelope bins for a panel of one of ``cols`` columns: :data:`BINS_PER_PX` per pixel
    column of a column's whole width (a panel is narrower; the layout does not change it)."""
    return int(np.ceil(fig.get_figwidth() * dpi / cols * BINS_PER_PX))


def plot_run(
    traces: Traces,
    path: Path | str,
    title: str,
    switch_s: float | None = None,
    last_s: float | None = 1200.0,
) -> Path:
    """Three stacked panels over time: PV/SP (cm), OP and compensated OP (%), stem position (%)."""
    t = traces.time_s
    start = 0 if last_s is None else max(0, traces.n - int(last_s / traces.dt))
    t = t[start:]
    plt = _pyplot()
    dpi = 110
    fig, axes = plt.subplots(3, 1, figsize=(10, 7.5), sharex=True)
    bins = _bins(fig, dpi)

    def line(ax: Any, y: Array, **kw: Any) -> None:
        ax.plot(*envelope(t, y[0, start:], bins), **kw)

    line(axes[0], traces.pv, lw=0.8, color="tab:blue", label="PV (level)")
    line(axes[0], traces.sp, lw=1.2, color="tab:green", label="SP")
    axes[0].set_ylabel("level, cm")
    line(axes[1], traces.command, lw=0.7, color="tab:orange", label="compensated OP")
    line(axes[1], traces.op, lw=1.0, color="tab:red", label="OP (PI output)")
    axes[1].set_ylabel("%")
    line(axes[2], traces.stem, lw=0.9, color="tab:purple", label="stem position")
    axes[2].set_ylabel("%")
    axes[2].set_xlabel("time, s")
    for ax in axes:
        if switch_s is not None and switch_s >= t[0]:
            ax.axvline(switch_s, color="k", ls="--", lw=0.8)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[0].set_title(title)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out


@dataclass(frozen=True)
class PanelWindow:
    """What one grid panel shows: a run's name and the last part of its SP, PV and stem (the
    first row of its traces), from sample ``start`` on."""

    name: str
    dt: float
    start: int
    sp: Array
    pv: Array
    stem: Array

    @property
    def time_s(self) -> Array:
        return (self.start + np.arange(self.pv.size, dtype=np.float64)) * self.dt

    @staticmethod
    def of(name: str, tr: Traces, last_s: float) -> PanelWindow:
        start = max(0, tr.n - int(last_s / tr.dt))
        return PanelWindow(
            name, tr.dt, start, tr.sp[0, start:], tr.pv[0, start:], tr.stem[0, start:]
        )


class GridFigure:
    """Up to ``panels`` scenario panels (PV and SP on the left axis, 0-30 cm; stem position on
    the right, 0-100 %), :data:`GRID_COLS` a row: built once, drawn as many grids as needed."""

    def __init__(self, panels: int) -> None:
        self._plt = plt = _pyplot()
        rows = max(1, (panels + GRID_COLS - 1) // GRID_COLS)
        self.fig, axes = plt.subplots(
            rows, GRID_COLS, figsize=(16, 3.2 * rows), squeeze=False, dpi=GRID_DPI
        )
        self.axes: list[tuple[Any, Any, Any, Any, Any, Any]] = []
        for ax in axes.flat[:panels]:
            (pv,) = ax.plot([], [], lw=0.7, color="tab:blue", label="PV")
            (sp,) = ax.plot([], [], lw=1.0, color="tab:green", label="SP")
            ax.set_ylim(0, 30)
            ax.set_ylabel("cm")
            ax2 = ax.twinx()
            (stem,) = ax2.plot([], [], lw=0.7, color="tab:purple", alpha=0.7, label="stem")
            ax2.set_ylim(0, 100)
            switch = ax.axvline(0.0, color="k", ls="--", lw=0.8)
            ax.grid(alpha=0.3)
            self.axes.append((ax, ax2, pv, sp, stem, switch))
        for ax in list(axes.flat)[panels:]:
            ax.axis("off")
        self._title = self.fig.suptitle("")
        height = self.fig.get_figheight()
        row_in = (height - GRID_TOP_IN - GRID_BOTTOM_IN - (rows - 1) * GRID_GAP_IN) / rows
        self.fig.subplots_adjust(
            left=GRID_LEFT,
            right=GRID_RIGHT,
            wspace=GRID_WSPACE,
            top=1.0 - GRID_TOP_IN / height,
            bottom=GRID_BOTTOM_IN / height,
            hspace=GRID_GAP_IN / row_in,
        )
        self._background: Any = None
        self._key: tuple[Any, ...] = ()

    def _foreground(self) -> list[Any]:
        """The artists each grid draws itself, in the order of a full drawing."""
        out = []
        for ax, ax2, pv, sp, stem, switch in self.axes:
            if ax.get_visible():
                out += [(ax, pv), (ax, sp), (ax, switch), (ax2, stem)]
        return [*out, (self.fig, self._title)]

    def draw(
        self,
        runs: list[tuple[str, Traces]],
        path: Path | str,
        title: str,
        switch_s: float | None = None,
        last_s: float = 600.0,
    ) -> Path:
        """One panel per run, the last ``last_s`` of its traces; a dashed line at ``switch_s``
        (the compensator switched on). Panels beyond the runs are left blank."""
        return self.draw_windows(
            [PanelWindow.of(n, tr, last_s) for n, tr in runs], path, title, switch_s
        )

    def draw_windows(
        self,
        windows: list[PanelWindow],
        path: Path | str,
        title: str,
        switch_s: float | None = None,
    ) -> Path:
        """:meth:`draw` of runs already cut to their shown windows."""
        if len(windows) > len(self.axes):
            raise ValueError(f"{len(windows)} runs for a grid of {len(self.axes)} panels")
        key: list[Any] = [len(windows)]
        for k, (ax, ax2, pv, sp, stem, switch) in enumerate(self.axes):
            ax.set_visible(k < len(windows))
            ax2.set_visible(k < len(windows))
            if k >= len(windows):
                continue
            w = windows[k]
            t = w.time_s
            bins = _bins(self.fig, GRID_DPI, GRID_COLS)
            pv.set_data(*envelope(t, w.pv, bins))
            sp.set_data(*envelope(t, w.sp, bins))
            stem.set_data(*envelope(t, w.stem, bins))
            span = float(t[-1] - t[0]) if t.size > 1 else 1.0
            xlim = (t[0] - X_MARGIN * span, t[-1] + X_MARGIN * span)
            ax.set_xlim(*xlim)
            switch.set_visible(switch_s is not None and switch_s >= t[0])
            switch.set_xdata([switch_s, switch_s])
            # y given: matplotlib then skips placing the title clear of top ticks (there are
            # none; the same pixels, a fifth of a background drawing saved)
            ax.set_title(w.name, fontsize=10, y=1.0)
            key += [w.name, *xlim]
        self._title.set_text(title)
        canvas = self.fig.canvas
        front = self._foreground()
        if tuple(key) != self._key:  # draw the background without the foreground, keep it
            shown = [a.get_visible() for _, a in front]
            for _, a in front:
                a.set_visible(False)
            canvas.draw()
            self._background, self._key = canvas.copy_from_bbox(self.fig.bbox), tuple(key)
            for (_, a), on in zip(front, shown, strict=True):
                a.set_visible(on)
        else:
            canvas.restore_region(self._background)
        for parent, artist in front:
            if artist.get_visible():
                parent.draw_artist(artist)
        out = Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        _write_png(canvas, out)
        return out

    def close(self) -> None:
        self._plt.close(self.fig)


#: zlib level of the PNGs: 1 writes a grid about 4x faster than PIL's default 6, the file ~1.5x
#: larger (measured on the table's grids; the pixels are the same, PNG is lossless)
PNG_COMPRESS_LEVEL = 1


def _write_png(canvas: Any, path: Path) -> None:
    """The canvas' pixels as they are (no redraw) to a PNG, as ``savefig`` writes it (but for
    the zlib level, :data:`PNG_COMPRESS_LEVEL`)."""
    from PIL import Image

    w, h = canvas.get_width_height()
    Image.frombuffer("RGBA", (w, h), canvas.buffer_rgba(), "raw", "RGBA", 0, 1).save(
        path, format="png", dpi=(GRID_DPI, GRID_DPI), compress_level=PNG_COMPRESS_LEVEL
    )


def plot_grid(
    runs: list[tuple[str, Traces]],
    path: Path | str,
    title: str,
    switch_s: float | None = None,
    last_s: float = 600.0,
) -> Path:
    """One grid drawn on a figure of its own (:class:`GridFigure`, for many: re-use one)."""
    grid = GridFigure(len(runs))
    try:
        return grid.draw(runs, path, title, switch_s, last_s)
    finally:
        grid.close()
