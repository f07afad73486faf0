"""The table's figures drawn in a second process (sim_rig/grid_painter.py, issue 26): the
same pixels as in this process, nothing lost when the child fails, no process left behind."""

from __future__ import annotations

import multiprocessing as mp
from pathlib import Path

import numpy as np
import pytest

from sim_rig import grid_painter
from sim_rig.grid_painter import GridPainter
from sim_rig.loop import Traces
from sim_rig.plots import GridFigure, PanelWindow

pytestmark = pytest.mark.timeout(300)


def _runs(seed: int, names: list[str], n: int = 6000) -> list[tuple[str, Traces]]:
    rng = np.random.default_rng(seed)
    return [
        (name, Traces(0.2, *(15.0 + np.cumsum(rng.normal(0.0, 0.2, (7, 1, n)), axis=2))))
        for name in names
    ]


def _pixels(path: Path) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(path))


def _draw_here(runs: list[tuple[str, Traces]], path: Path, last_s: float) -> Path:
    grid = GridFigure(4)
    try:
        return grid.draw(runs, path, "title", switch_s=300.0, last_s=last_s)
    finally:
        grid.close()


def test_a_window_starts_where_the_draw_starts() -> None:
    ((name, tr),) = _runs(3, ["a"], n=1000)
    w = PanelWindow.of(name, tr, last_s=60.0)
    assert w.start == 1000 - 300
    np.testing.assert_array_equal(w.time_s, tr.time_s[w.start :])
    np.testing.assert_array_equal(w.pv, tr.pv[0, w.start :])


@pytest.mark.skipif("fork" not in mp.get_all_start_methods(), reason="needs fork")
def test_the_child_draws_the_pixels_drawn_here(tmp_path: Path) -> None:
    a, b = _runs(1, ["k/u", "k/o", "h/u"]), _runs(2, ["k/u", "k/o", "h/u", "h/o"])
    painter = GridPainter(4)
    try:
        assert painter._proc is not None and painter._proc.is_alive()
        painter.draw(a, tmp_path / "a.png", "title", switch_s=300.0)
        painter.draw(b, tmp_path / "b.png", "title", switch_s=300.0, last_s=900.0)
        files = painter.finish()
    finally:
        painter.close()
    assert painter.failure is None
    assert files == [tmp_path / "a.png", tmp_path / "b.png"]
    assert painter._proc is None  # ended
    here_a = _draw_here(a, tmp_path / "here_a.png", 600.0)
    here_b = _draw_here(b, tmp_path / "here_b.png", 900.0)
    np.testing.assert_array_equal(_pixels(files[0]), _pixels(here_a))
    np.testing.assert_array_equal(_pixels(files[1]), _pixels(here_b))


def _failing_serve(conn: object, panels: int) -> None:
    raise RuntimeError("no drawing today")


@pytest.mark.skipif("fork" not in mp.get_all_start_methods(), reason="needs fork")
def test_a_failed_child_leaves_the_figures_to_this_process(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A child that dies without an answer (here: at once, its end of the pipe closed):
    every queued grid is drawn here, the failure is said."""
    monkeypatch.setattr(grid_painter, "_serve", _failing_serve)
    runs = _runs(4, ["k/u", "k/o"])
    painter = GridPainter(4)
    try:
        painter.draw(runs, tmp_path / "a.png", "title", switch_s=300.0)
        files = painter.finish()
    finally:
        painter.close()
    assert files == [tmp_path / "a.png"]
    assert painter.failure is not None and "went away" in painter.failure
    here = _draw_here(runs, tmp_path / "here.png", 600.0)
    np.testing.assert_array_equal(_pixels(files[0]), _pixels(here))


@pytest.mark.skipif("fork" not in mp.get_all_start_methods(), reason="needs fork")
def test_an_error_in_the_child_comes_back_and_the_grid_is_drawn_here(tmp_path: Path) -> None:
    """A job the child cannot draw (more panels than its figure: checked only there when the
    parent's check is bypassed) answers with the child's traceback; the parent draws."""
    painter = GridPainter(2)
    runs = _runs(5, ["a", "b"])
    try:
        painter.draw(runs, tmp_path / "a.png", "title")
        painter.panels = 3  # the parent's check passes, the child's figure has 2 panels
        painter.draw(_runs(6, ["a", "b", "c"]), tmp_path / "b.png", "title")
        painter.panels = 3
        files = painter.finish()
    finally:
        painter.close()
    assert painter.failure is not None and "3 runs for a grid of 2 panels" in painter.failure
    assert files == [tmp_path / "a.png", tmp_path / "b.png"]  # drawn here, on 3 panels


def test_closing_unfinished_ends_the_child() -> None:
    """A table that fails before its figures (bad option, Ctrl-C) leaves no process."""
    painter = GridPainter(4)
    proc = painter._proc
    painter.close()
    painter.close()  # twice is fine
    if proc is not None:
        assert not proc.is_alive()


def test_without_parallel_the_grids_are_drawn_here(tmp_path: Path) -> None:
    painter = GridPainter(4, parallel=False)
    assert painter._proc is None
    runs = _runs(7, ["a"])
    painter.draw(runs, tmp_path / "a.png", "title", switch_s=300.0)
    assert painter.finish() == [tmp_path / "a.png"]
    assert painter.failure is None
    with pytest.raises(ValueError, match="5 runs for a grid of 4 panels"):
        painter.draw(_runs(8, list("abcde")), tmp_path / "b.png", "title")


def test_the_whole_table_writes_every_grid_from_the_child(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``sim-rig study --table``: the 13 grids (Table 7.9's 9 and the moves family's 4) as
    PNGs, in the JSON, drawn by the second process (no note that this one drew them)."""
    from PIL import Image

    from sim_rig.cli import main

    out = tmp_path / "table"
    args = ["study", "--table", "--seeds", "1", "--settle-s", "300", "--run-s", "200"]
    code = main([*args, "--json", "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "figures drawn in this process" not in captured.err
    import json

    plots = [Path(p) for p in json.loads(captured.out)["plots"]]
    names = {p.stem for p in plots}
    assert len(plots) == 13 and {"none", "knocker", "two_move", "four_move"} <= names
    for p in plots:
        with Image.open(p) as im:
            assert im.format == "PNG" and im.size[0] == 16 * 90
