"""Paper-layout result tables: splits as (EPE, D1) column pairs, Total last, best in bold.

A row is ``(label, {split: {"epe": ..., "d1": ...}, ..., "Total": {...}})``;
numbers print with 3 decimals (D1 in percent), the lowest of each column in
bold. :func:`rows_from_results` turns evaluation results into rows.
"""

from __future__ import annotations

import math
from typing import Any, Iterable

Row = tuple[str, dict[str, dict[str, float]]]


def rows_from_results(results: Iterable[dict[str, Any]], label_key: str = "method") -> tuple[list[Row], list[str], str]:
    """Rows, the split order (Total last) and the outlier name from evaluation result dicts."""
    rows: list[Row] = []
    splits: list[str] = []
    outlier = "D1"
    for res in results:
        label = res[label_key]["name"] if isinstance(res.get(label_key), dict) else str(res.get(label_key))
        cells = {k: v for k, v in res["splits"].items()}
        cells["Total"] = res["total"]
        rows.append((label, cells))
        for k in res["splits"]:
            if k not in splits:
                splits.append(k)
        outlier = res.get("protocol", {}).get("outlier_name", outlier)
    return rows, splits + ["Total"], outlier


def _best(rows: list[Row], columns: list[str]) -> dict[tuple[str, str], float]:
    best = {}
    for col in columns:
        for key in ("epe", "d1"):
            vals = [r[1][col][key] for r in rows if col in r[1] and _finite(r[1][col].get(key))]
            if vals:
                best[(col, key)] = min(vals)
    return best


def _finite(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x)


def _cell(row: dict, col: str, key: str, best: dict, bold: tuple[str, str], digits: int) -> str:
    v = row.get(col, {}).get(key)
    if not _finite(v):
        return "-"
    text = f"{v:.{digits}f}"
    if len(best) and best.get((col, key)) is not None and round(v, digits) == round(best[(col, key)], digits):
        return f"{bold[0]}{text}{bold[1]}"
    return text


def markdown_table(rows: list[Row], columns: list[str], outlier: str = "D1", digits: int = 3,
                   bold_best: bool = True) -> str:
    """Markdown: ``| Method | Coral EPE | Coral D1 | ... | Total EPE | Total D1 |``."""
    best = _best(rows, columns) if bold_best and len(rows) > 1 else {}
    head = ["Method"] + [f"{c} {m}" for c in columns for m in ("EPE", outlier)]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join([":---"] + ["---:"] * (len(head) - 1)) + "|"]
    for label, cells in rows:
        vals = [_cell(cells, c, k, best, ("**", "**"), digits) for c in columns for k in ("epe", "d1")]
        lines.append("| " + " | ".join([label] + vals) + " |")
    return "\n".join(lines) + "\n"


def _tex(text: str) -> str:
    for a, b in (("\\", r"\textbackslash{}"), ("_", r"\_"), ("%", r"\%"), ("&", r"\&"), ("#", r"\#")):
        text = text.replace(a, b)
    return text


def latex_table(rows: list[Row], columns: list[str], outlier: str = "D1", digits: int = 3,
                bold_best: bool = True) -> str:
    """A booktabs ``tabular`` in the paper's Table 1 layout (multicolumn split headers, cmidrules)."""
    best = _best(rows, columns) if bold_best and len(rows) > 1 else {}
    n = len(columns)
    out = [rf"\begin{{tabular}}{{l*{{{2 * n}}}{{c}}}}", r"\toprule"]
    out.append(r"\multirow{2}{*}{Method} & " + " & ".join(rf"\multicolumn{{2}}{{c}}{{{_tex(c)}}}" for c in columns) + r" \\")
    out.append("".join(rf"\cmidrule(lr){{{2 + 2 * i}-{3 + 2 * i}}}" for i in range(n)))
    out.append(" & " + " & ".join(rf"EPE$\downarrow$ & {_tex(outlier)}$\downarrow$" for _ in columns) + r" \\")
    out.append(r"\midrule")
    for label, cells in rows:
        vals = [_cell(cells, c, k, best, (r"\textbf{", "}"), digits) for c in columns for k in ("epe", "d1")]
        out.append(" & ".join([_tex(label)] + vals) + r" \\")
    out += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(out) + "\n"
