"""Markdown tables, as the benchmark scripts print them beside their numbers."""
from __future__ import annotations


def table(headers, rows) -> str:
    """A Markdown table: one header row, then one row per item of `rows` (cells shown with str)."""
    out = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)
