"""Result tables turn a column per entry in a terminal too narrow for a row per entry."""

from __future__ import annotations

import io

from rich.console import Console

from neudon_core.bench.real import HEADERS, rich_table


def _entry(name: str) -> dict:
    return {"name": name, "kind": "object", "masks": False, "background": "nerf++", "image": "1000x658",
            "psnr": 19.88, "largest_component": 0.984, "outside_roi": 0.06, "faces": 348638,
            "s_per_it": 0.502, "fit_s": 2382.0, "warnings": []}


def _shown(table, width: int) -> str:
    buf = io.StringIO()
    Console(file=buf, width=width, color_system=None).print(table)
    return buf.getvalue()


def test_a_narrow_terminal_gets_every_figure_whole():
    rows = [_entry("figurine"), _entry("fox")]
    narrow = Console(file=io.StringIO(), width=80)
    text = _shown(rich_table(rows, narrow), 80)
    for figure in ("19.88", "98.4%", "348,638", "0.502", "39.7 min", "held-out PSNR", "figurine"):
        assert figure in text, figure
    assert "…" not in text
    assert len(rich_table(rows, narrow).columns) == 3  # the metric, then one per capture


def test_a_wide_terminal_keeps_a_row_per_entry():
    rows = [_entry("figurine")]
    t = rich_table(rows, Console(file=io.StringIO(), width=240))
    assert len(t.columns) == len(HEADERS) and t.row_count == 1
    assert len(rich_table(rows).columns) == len(HEADERS)  # no terminal given: as before
