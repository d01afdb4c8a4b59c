"""Paper-layout result tables: splits as (EPE, outlier rate) column pairs, Total last, best in bold.

A row is ``(label, {split: {"epe": ..., KEY: ...}, ..., "Total": {...}})``
where ``KEY`` is the protocol's ``outlier_key`` (``d1`` for KITTI's D1,
``bad2.0`` for Middlebury's bad-2.0); the tables take it as ``key`` and head
the column with the protocol's ``outlier_name`` (``D1``, ``bad-2.0``).
Numbers print with 3 decimals (rates in percent), the lowest of each column
in bold. :func:`rows_from_results` turns evaluation results into rows.
"""

from __future__ import annotations

import math
from typing import Any, Iterable

from .protocols import stored_outlier_key

Row = tuple[str, dict[str, dict[str, float]]]


def rows_from_results(results: Iterable[dict[str, Any]],
                      label_key: str = "method") -> tuple[list[Row], list[str], str, str]:
    """Rows, the split order (Total last), the outlier name and its key, from evaluation result dicts.

    Each result's outlier rate is read where it is stored (:func:`stored_outlier_key`:
    results written before protocols declared a key hold it under ``d1``) and the
    rows hold it under the protocol's declared key. One table holds one outlier test.
    """
    results = list(results)
    protocols = [res.get("protocol") or {} for res in results]
    names = list(dict.fromkeys(p.get("outlier_name", "D1") for p in protocols))
    if len(names) > 1:
        raise ValueError(f"one table, one outlier rate: these results report {', '.join(names)}")
    declared = [p["outlier_key"] for p in protocols if "outlier_key" in p]
    key = declared[0] if declared else "d1"
    rows: list[Row] = []
    splits: list[str] = []
    for res, protocol in zip(results, protocols):
        label = res[label_key]["name"] if isinstance(res.get(label_key), dict) else str(res.get(label_key))
        stored = stored_outlier_key(protocol)
        cells = {k: {**v, key: v.get(stored)} for k, v in [*res["splits"].items(), ("Total", res["total"])]}
        rows.append((label, cells))
        for k in res["splits"]:
            if k not in splits:
                splits.append(k)
    return rows, splits + ["Total"], names[0] if names else "D1", key


def _best(rows: list[Row], columns: list[str], outlier_key: str) -> dict[tuple[str, str], float]:
    best = {}
    for col in columns:
        for key in ("epe", outlier_key):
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
                   bold_best: bool = True, key: str = "d1") -> str:
    """Markdown: ``| Method | Coral EPE | Coral D1 | ... | Total EPE | Total D1 |``.

    ``outlier`` heads the outlier columns, ``key`` is where the cells hold that rate.
    """
    best = _best(rows, columns, key) if bold_best and len(rows) > 1 else {}
    head = ["Method"] + [f"{c} {m}" for c in columns for m in ("EPE", outlier)]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join([":---"] + ["---:"] * (len(head) - 1)) + "|"]
    for label, cells in rows:
        vals = [_cell(cells, c, k, best, ("**", "**"), digits) for c in columns for k in ("epe", key)]
        lines.append("| " + " | ".join([label] + vals) + " |")
    return "\n".join(lines) + "\n"


def _tex(text: str) -> str:
    for a, b in (("\\", r"\textbackslash{}"), ("_", r"\_"), ("%", r"\%"), ("&", r"\&"), ("#", r"\#")):
        text = text.replace(a, b)
    return text


def latex_table(rows: list[Row], columns: list[str], outlier: str = "D1", digits: int = 3,
                bold_best: bool = True, key: str = "d1") -> str:
    """A booktabs ``tabular`` in the paper's Table 1 layout (multicolumn split headers, cmidrules)."""
    best = _best(rows, columns, key) if bold_best and len(rows) > 1 else {}
    n = len(columns)
    out = [rf"\begin{{tabular}}{{l*{{{2 * n}}}{{c}}}}", r"\toprule"]
    out.append(r"\multirow{2}{*}{Method} & " + " & ".join(rf"\multicolumn{{2}}{{c}}{{{_tex(c)}}}" for c in columns) + r" \\")
    out.append("".join(rf"\cmidrule(lr){{{2 + 2 * i}-{3 + 2 * i}}}" for i in range(n)))
    out.append(" & " + " & ".join(rf"EPE$\downarrow$ & {_tex(outlier)}$\downarrow$" for _ in columns) + r" \\")
    out.append(r"\midrule")
    for label, cells in rows:
        vals = [_cell(cells, c, k, best, (r"\textbf{", "}"), digits) for c in columns for k in ("epe", key)]
        out.append(" & ".join([_tex(label)] + vals) + r" \\")
    out += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(out) + "\n"
