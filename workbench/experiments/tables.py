"""Markdown tables for the reports (pandas' ``to_markdown`` needs tabulate, which we do not install)."""

from __future__ import annotations

import pandas as pd

__all__ = ["markdown_table", "save_figure"]


def markdown_table(df: pd.DataFrame, columns=None, *, index: bool = False, digits: int = 3) -> str:
    """A GitHub-flavoured markdown table of `df` (floats to `digits` significant digits).

    Examples
    --------
    >>> print(markdown_table(pd.DataFrame({"a": [1.23456], "b": ["x"]})), end="")
    | a | b |
    |---|---|
    | 1.23 | x |
    """
    d = df.reset_index() if index else df
    if columns is not None:
        d = d[[c for c in columns if c in d.columns]]
    d = d.copy()
    for c in d.columns:
        if d[c].dtype.kind == "f":
            d[c] = d[c].map(lambda v: f"{v:.{digits}g}")
    head = "| " + " | ".join(str(c) for c in d.columns) + " |\n|" + "---|" * len(d.columns) + "\n"
    return head + "".join("| " + " | ".join(str(v) for v in row) + " |\n" for row in d.itertuples(index=False))


def save_figure(fig, path, *, dpi: int = 110) -> None:
    """Write a matplotlib figure as PNG atomically (laid out tight), then close it."""
    import io

    import matplotlib.pyplot as plt

    from .._files import atomic_write

    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    with atomic_write(path, "wb") as fh:
        fh.write(buf.getvalue())
