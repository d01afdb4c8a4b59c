"""Reports of an experiment run: Markdown, LaTeX and CSV, ours beside the paper's numbers.

Every row of the spec's table appears twice, ``LABEL (ours)`` with what this
run measured and ``LABEL (paper)`` with the numbers transcribed from the
paper (where the spec gives them); a cell this run could not fill says why
below the table ("not run: missing X"), never a number. The text depends
only on ``results.json`` and the spec, so the same results give the same
bytes (timings live in ``timings.json``).
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any

from ..stereo.protocols import get_protocol
from ..stereo.tables import latex_table, markdown_table
from .runner import upgrade_cells
from .spec import Spec


def _outlier(spec: Spec) -> tuple[str, str]:
    """The name (table header) and the cells' key of the spec protocol's outlier rate: D1/d1, bad-2.0/bad2.0."""
    protocol = get_protocol(spec.protocol)
    return protocol.outlier_name, protocol.outlier_key


def _cells(spec: Spec, results: dict[str, Any]) -> dict[str, Any]:
    """The measured cells, results written before protocols declared their key read too."""
    return upgrade_cells(results["cells"], _outlier(spec)[1])


RANDOM = "RANDOM weights"


def _random(results: dict[str, Any], label: str) -> bool:
    """Whether the row ``label`` is built on data refined with the tiny random diffusion weights."""
    return bool(results.get("random_weights", {}).get(label))


def _ours(results: dict[str, Any], label: str) -> str:
    return f"{label} (ours, {RANDOM})" if _random(results, label) else f"{label} (ours)"


def _random_note(results: dict[str, Any]) -> list[str]:
    marked = results.get("random_weights") or {}
    if not marked:
        return []
    return ["", f"Rows marked {RANDOM} are built on data refined with the tiny random SD 1.5 / ControlNet weights "
            "(aquastereo.diffusion.tiny): they show that the pipeline runs, not what the method gives. "
            + "; ".join(f"{label}: {', '.join(steps)}" for label, steps in marked.items()) + "."]


def _rows(spec: Spec, results: dict[str, Any]):
    rows, notes = [], []
    columns = [c.name for c in spec.columns]
    key = _outlier(spec)[1]
    cells = _cells(spec, results)
    for row in spec.rows:
        ours, paper = {}, {}
        for col in columns:
            cell = cells.get(row.label, {}).get(col, {})
            if "not_run" in cell:
                notes.append(f"{row.label}, {col}: not run: {cell['not_run']}")
            else:
                ours[col] = {"epe": cell.get("epe"), key: cell.get(key)}
            if col in row.paper:
                epe, rate = row.paper[col]
                paper[col] = {"epe": epe, key: rate}
        rows.append((_ours(results, row.label), ours))
        if row.paper:
            rows.append((f"{row.label} (paper)", paper))
    return rows, columns, notes


def _fmt(v: Any, digits: int = 3) -> str:
    return f"{v:.{digits}f}" if isinstance(v, (int, float)) and math.isfinite(v) else "-"


def markdown(spec: Spec, results: dict[str, Any]) -> str:
    rows, columns, notes = _rows(spec, results)
    out = [f"# {spec.title}", "", f"Scale: {results['scale']}. Protocol: {spec.protocol}."]
    if spec.paper.get("table"):
        out[-1] += f" Paper numbers: {spec.paper['table']} of the paper, as the spec transcribes them."
    name, key = _outlier(spec)
    out += ["", markdown_table(rows, columns, name, digits=spec.digits, bold_best=False, key=key).rstrip()]
    out += _random_note(results)
    if spec.extra:
        head = ["Row"] + [f"{e} (ours)" for e in spec.extra] + [f"{e} (paper)" for e in spec.extra]
        out += ["", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for row in spec.rows:
            mine = results.get("extras", {}).get(row.label, {})
            label = f"{row.label} ({RANDOM})" if _random(results, row.label) else row.label
            out.append("| " + " | ".join([label] + [_fmt(mine.get(e), 2) for e in spec.extra]
                                         + [_fmt(row.paper.get(e), 2) for e in spec.extra]) + " |")
    if notes:
        out += ["", "Not run:", ""] + [f"- {n}" for n in notes]
    spread = _spread_lines(spec, results)
    if spread:
        out += ["", f"Mean ± spread over {results.get('seeds')} seeds (sample standard deviation; EPE, "
                f"{name}):", "", "| Row | " + " | ".join(columns) + " |", "|" + "---|" * (len(columns) + 1)] + spread
    if results.get("conclusions"):
        out += ["", "Claims:", ""]
        for c in results["conclusions"]:
            if c["verdict"] == "not run":
                out.append(f"- {c['says']}: not run")
            else:
                noise = f" ± {_fmt(c['noise'])} spread" if "noise" in c else ""
                data = f"; {c['column_data']}" if c.get("column_data") else ""
                rnd = (f"; built on {RANDOM}, so it says nothing about the method"
                       if any(_random(results, r) for r in c["rows"]) else "")
                out.append(f"- {c['says']}: **{c['verdict']}** ({c['rows'][0]} {c['metric'].upper()} "
                           f"{_fmt(c['better'])} vs {c['rows'][1]} {_fmt(c['than'])}{noise}, {c['column']}{data}{rnd})")
    stats = results.get("dataset_stats")
    if stats:
        keys = sorted({k for s in stats.values() for k in s})
        out += ["", "Appearance of the datasets (aquastereo check --stats, means over samples):", "",
                "| dataset | " + " | ".join(keys) + " |", "|" + "---|" * (len(keys) + 1)]
        for name in sorted(stats):
            out.append(f"| {name} | " + " | ".join(_fmt(stats[name].get(k)) for k in keys) + " |")
    return "\n".join(out) + "\n"


def _spread_lines(spec: Spec, results: dict[str, Any]) -> list[str]:
    """Markdown rows of the cells measured over several seeds: mean ± spread of EPE and the outlier rate."""
    key = _outlier(spec)[1]
    cells = _cells(spec, results)
    lines = []
    for row in spec.rows:
        got = [cells.get(row.label, {}).get(c.name, {}) for c in spec.columns]
        if not any("spread" in g for g in got):
            continue
        text = [(f"{_fmt(g.get('epe'))} ± {_fmt(g['spread'].get('epe'))} / {_fmt(g.get(key), 1)} ± "
                 f"{_fmt(g['spread'].get(key), 1)}"
                 if "spread" in g else "-") for g in got]
        lines.append(f"| {row.label} | " + " | ".join(text) + " |")
    return lines


def latex(spec: Spec, results: dict[str, Any]) -> str:
    rows, columns, _ = _rows(spec, results)
    name, key = _outlier(spec)
    return latex_table(rows, columns, name, digits=spec.digits, bold_best=False, key=key)


def csv_text(spec: Spec, results: dict[str, Any]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    key = _outlier(spec)[1]
    cells = _cells(spec, results)
    w.writerow(["row", "source", "column", "epe", key, "note"])
    for row in spec.rows:
        for col in spec.columns:
            cell = cells.get(row.label, {}).get(col.name, {})
            note = f"not run: {cell['not_run']}" if "not_run" in cell else ""
            if _random(results, row.label):
                note = "; ".join(n for n in (RANDOM, note) if n)
            w.writerow([row.label, "ours", col.name, cell.get("epe", ""), cell.get(key, ""), note])
            if col.name in row.paper:
                w.writerow([row.label, "paper", col.name, *row.paper[col.name], ""])
    return buf.getvalue()


def plot(spec: Spec, results: dict[str, Any], path: Path) -> bool:
    """EPE per row and column (ours as bars, the paper's as dots); False when matplotlib is absent."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    import numpy as np

    labels = [r.label for r in spec.rows]
    cols = [c.name for c in spec.columns]
    width = 0.8 / max(1, len(cols))
    fig, ax = plt.subplots(figsize=(max(5.0, 0.9 * len(labels) * max(1, len(cols)) ** 0.5 + 2), 3.6))
    x = np.arange(len(labels))
    for j, col in enumerate(cols):
        ours = [results["cells"].get(lab, {}).get(col, {}).get("epe", np.nan) for lab in labels]
        paper = [r.paper.get(col, [np.nan])[0] for r in spec.rows]
        pos = x + (j - (len(cols) - 1) / 2) * width
        ax.bar(pos, [np.nan if v is None else v for v in ours], width, label=f"{col} (ours)")
        if any(np.isfinite(v) for v in paper):
            ax.plot(pos, paper, "k.", ms=6, label="paper" if j == 0 else None)
    for i, lab in enumerate(labels):
        if not any(isinstance(results["cells"].get(lab, {}).get(c, {}).get("epe"), (int, float)) for c in cols):
            ax.text(i, 0.02, "not run", ha="center", va="bottom", fontsize=8, color="0.4",
                    transform=ax.get_xaxis_transform())
    ticks = [f"{lab}\n[{RANDOM}]" if _random(results, lab) else lab for lab in labels]
    ax.set_xticks(x, ticks, rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("EPE (px)")
    ax.set_title(f"{spec.title} [{results['scale']}]", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110, metadata={"Software": None})
    plt.close(fig)
    return True


def write_report(spec: Spec, results: dict[str, Any], run_dir: str | Path) -> list[Path]:
    run_dir = Path(run_dir)
    paths = []
    for name, text in (("report.md", markdown(spec, results)), ("report.tex", latex(spec, results)),
                       ("report.csv", csv_text(spec, results))):
        p = run_dir / name
        p.write_text(text)
        paths.append(p)
    if plot(spec, results, run_dir / "report.png"):
        paths.append(run_dir / "report.png")
    return paths


def load_run(run_dir: str | Path):
    """The spec (as the run resolved it) and the results of a run directory."""
    from ..errors import InputError
    from .spec import parse_spec

    run_dir = Path(run_dir)
    meta, res = run_dir / "experiment.json", run_dir / "results.json"
    if not meta.is_file() or not res.is_file():
        raise InputError(f"{run_dir} holds no finished experiment run (expected experiment.json and results.json)")
    doc = json.loads(meta.read_text())
    spec = parse_spec(doc["spec"], doc.get("spec_path", str(meta)), None)
    spec.scale = doc["scale"]
    return spec, json.loads(res.read_text())
