"""Result tables of the apps scripts as Markdown (readable in a terminal, pasted into docs as they are)."""

from __future__ import annotations

from typing import Sequence


def markdown_table(columns: Sequence[str], rows: Sequence[Sequence[object]], title: str | None = None,
                   left: Sequence[str] = ()) -> str:
    """A Markdown table, cells padded to their column width; ``left``: the columns aligned left (text), others
    right (numbers); ``title``: a bold line above it."""
    cells = [[str(c) for c in columns]] + [[("" if v is None else str(v)) for v in r] for r in rows]
    widths = [max(len(r[k]) for r in cells) for k in range(len(columns))]
    lefts = [c in left for c in columns]

    def line(r: list[str]) -> str:
        return "| " + " | ".join(v.ljust(w) if lf else v.rjust(w) for v, w, lf in zip(r, widths, lefts)) + " |"

    rule = "|" + "|".join((":" + "-" * (w + 1)) if lf else ("-" * (w + 1) + ":") for w, lf in zip(widths, lefts)) + "|"
    out = [line(cells[0]), rule, *(line(r) for r in cells[1:])]
    return "\n".join(([f"**{title}**", ""] if title else []) + out)
