"""Markdown tables and regenerable sections (`<!-- begin NAME -->` ... `<!-- end NAME -->`) of a file."""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any, Sequence

from ..atomic import write_text


def fmt(v: Any, digits: int = 4) -> str:
    """Numbers for tables: None / NaN as an em dash, floats with fixed digits."""
    if v is None:
        return "—"
    if isinstance(v, float):
        if not math.isfinite(v):
            return "—"
        return f"{v:.{digits}f}"
    return str(v)


def md_table(headers: Sequence[str], rows: Sequence[Sequence[Any]], align_right_from: int = 1) -> str:
    head = "| " + " | ".join(headers) + " |"
    sep = "|" + "|".join("---" if i < align_right_from else "---:" for i in range(len(headers))) + "|"
    body = ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join([head, sep, *body]) + "\n"


def replace_section(path: str | Path, name: str, body: str, title: str | None = None) -> Path:
    """Replace the text between this section's markers (append the section when absent); atomic write."""
    path = Path(path)
    begin, end = f"<!-- begin {name} -->", f"<!-- end {name} -->"
    block = f"{begin}\n{body.rstrip()}\n{end}\n"
    text = path.read_text() if path.is_file() else (f"# {title}\n\n" if title else "")
    pat = re.compile(re.escape(begin) + r".*?" + re.escape(end) + r"\n?", re.S)
    if pat.search(text):
        text = pat.sub(lambda _: block, text, count=1)
    else:
        text = text.rstrip() + ("\n\n" if text.strip() else "") + block
    return write_text(path, text)
