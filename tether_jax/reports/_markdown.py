"""Markdown pieces shared by the generated documents."""

from __future__ import annotations


def table(header, rows) -> str:
    """A Markdown table, ending with a newline.

    Args:
        header: the column titles.
        rows: the rows, each a sequence of cell texts.

    Returns:
        The table's text.
    """
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"
