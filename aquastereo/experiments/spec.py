"""Experiment specs: datasets to build, models to train, a table to fill, the paper's numbers beside it.

A spec is YAML (see ``experiments/*.yaml``)::

    name: table5-distillation
    title: Self-distillation variants on UWStereo (paper Table 5)
    paper: {table: tab:ablation-distill-total}      # where the paper's numbers come from
    inputs: {uwstereo: "UWStereo root (the release as downloaded)"}   # paths the user supplies
    scales:                        # overrides deep-merged into the spec; the first is the default
      paper: {}
      cpu: {models: {teacher: {train: {steps: 200}}}}
    datasets:                      # each one of:
      uw: {generate: {source: "procedural:96x128", num: 16, renderer: analytic}}   # built with generate
      clean: {clean_of: uw}        # the clean source pairs of a generated store
      test: {spec: "uwstereo:${uwstereo}"}                                          # any loader spec
    models:                        # each one of:
      teacher: {train: {model: {preset: small}, train: ["@clean"], steps: 300}}    # aquastereo train
      student: {distill: {teacher: "@teacher", train: ["@uw"], variant: none}}    # aquastereo distill
      released: {checkpoint: "${igev_sceneflow}", model: {preset: igev}}          # a file (of that network)
      fs-features: {network: foundationstereo-features}                            # one this version lacks
    table:
      protocol: paper
      columns: [Total]             # splits of the row's dataset, or {name, dataset, split}
      rows:
        - {label: Baseline, model: student, dataset: test, paper: {Total: [2.953, 12.144]}}
    conclusions:
      - {says: "distillation beats the baseline", better: Ours, than: Baseline, column: Total}

``@NAME`` refers to a dataset (its loader spec) or a model (its checkpoint);
``${INPUT}`` to an input path given with ``--input NAME=PATH``. A step that
needs a missing input, or an absent network, is "not run", and so is
everything that depends on it.
"""

from __future__ import annotations

import copy
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from ..errors import InputError

TOP_KEYS = {"name", "title", "description", "paper", "inputs", "scales", "datasets", "models", "table",
            "conclusions", "report", "seeds"}
DATASET_KINDS = ("generate", "clean_of", "spec")
MODEL_KINDS = ("train", "distill", "checkpoint", "network")
ROW_KEYS = {"label", "model", "method", "dataset", "paper", "built_from", "note"}
TABLE_KEYS = {"protocol", "columns", "rows", "limit", "extra", "digits"}
EXTRAS = ("break_px", "gen_s")
REF = re.compile(r"@([A-Za-z0-9_.-]+)")
INPUT = re.compile(r"\$\{([A-Za-z0-9_.-]+)\}")
#: Networks the tables name that this version does not build; their rows are "not run".
ABSENT_NETWORKS = {"foundationstereo-features": "the FoundationStereo feature extractor",
                   "vggt-attention": "the VGGT-style attention extractor"}


class _UniqueKeyLoader(yaml.SafeLoader):
    """SafeLoader that refuses a key given twice in one mapping (PyYAML keeps the last silently)."""


def _mapping(loader, node, deep=False):
    seen = set()
    for key_node, _ in node.value:
        if key_node.tag == "tag:yaml.org,2002:merge":  # "<<: *anchor": merged keys may be overridden
            continue
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise InputError(f"line {key_node.start_mark.line + 1}: {key!r} is given twice")
        seen.add(key)
    return loader.construct_mapping(node, deep=deep)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _mapping)


def deep_merge(base: Any, over: Any) -> Any:
    """``over`` on top of ``base``, mappings merged key by key; a ``null`` in ``over`` removes the key."""
    if isinstance(base, dict) and isinstance(over, dict):
        out = dict(base)
        for k, v in over.items():
            if v is None:
                out.pop(k, None)
            else:
                out[k] = deep_merge(base.get(k), v) if k in base else copy.deepcopy(v)
        return out
    return copy.deepcopy(over)


@dataclass
class Column:
    name: str
    dataset: str | None = None  # None: the row's dataset
    split: str | None = None  # None: the column's name is the split ("Total": the whole set)


@dataclass
class Row:
    label: str
    model: str | None = None
    method: str | None = None
    dataset: str | None = None
    paper: dict[str, list[float | None]] = field(default_factory=dict)
    built_from: str | None = None
    note: str | None = None


@dataclass
class Spec:
    name: str
    title: str
    scale: str
    scales: list[str]
    raw: dict[str, Any]  # the spec after the scale's overrides, before inputs are substituted
    inputs: dict[str, str]
    datasets: dict[str, dict[str, Any]]
    models: dict[str, dict[str, Any]]
    protocol: str
    columns: list[Column]
    rows: list[Row]
    extra: list[str]
    limit: int | None
    digits: int
    conclusions: list[dict[str, Any]]
    paper: dict[str, Any]
    path: str = ""
    seeds: int = 1  # each trained model is trained this many times (seeds seed, seed + 1, ...)


def _where(path: str, *keys: Any) -> str:
    return ": ".join([path, ".".join(str(k) for k in keys)]) if keys else path


def _check_keys(obj: Any, allowed: set[str], where: str) -> dict:
    if not isinstance(obj, dict):
        raise InputError(f"{where}: expected a mapping")
    unknown = sorted(set(obj) - allowed)
    if unknown:
        raise InputError(f"{where}: unknown keys {', '.join(unknown)} (known: {', '.join(sorted(allowed))})")
    return obj


def _matches(value: Any, pattern: re.Pattern) -> set[str]:
    """The first groups of ``pattern`` in every string inside a value (strings, lists, mappings)."""
    if isinstance(value, str):
        return set(pattern.findall(value))
    items = value.values() if isinstance(value, dict) else value if isinstance(value, (list, tuple)) else ()
    return set().union(*(_matches(v, pattern) for v in items))


def refs(value: Any) -> set[str]:
    """Every ``@NAME`` inside a value."""
    return _matches(value, REF)


def input_names(value: Any) -> set[str]:
    """Every ``${INPUT}`` inside a value."""
    return _matches(value, INPUT)


def load_spec(path: str | Path, scale: str | None = None) -> Spec:
    path = Path(path)
    if not path.is_file():
        raise InputError(f"experiment spec not found: {path}")
    try:
        data = yaml.load(path.read_text(), Loader=_UniqueKeyLoader)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None
    except yaml.YAMLError as exc:
        raise InputError(f"{path}: not valid YAML: {str(exc).splitlines()[0]}") from None
    return parse_spec(data, str(path), scale)


def parse_spec(data: Any, where: str = "spec", scale: str | None = None) -> Spec:
    data = _check_keys(data, TOP_KEYS, where)
    for key in ("name", "datasets", "models", "table"):
        if key not in data:
            raise InputError(f"{where}: missing '{key}'")
    scales = data.get("scales") or {"default": {}}
    if not isinstance(scales, dict) or not scales:
        raise InputError(f"{where}: scales must map scale names to overrides")
    names = list(scales)
    scale = scale or names[0]
    if scale not in scales:
        raise InputError(f"{where}: no scale {scale!r} (this spec has: {', '.join(names)})")
    over = scales[scale] or {}
    _check_keys(over, TOP_KEYS - {"name", "scales"}, _where(where, "scales", scale))
    merged = deep_merge({k: v for k, v in data.items() if k != "scales"}, over)

    inputs = merged.get("inputs") or {}
    if not isinstance(inputs, dict):
        raise InputError(f"{where}: inputs must map names to what each path is")
    datasets = merged.get("datasets") or {}
    models = merged.get("models") or {}
    if not isinstance(datasets, dict) or not isinstance(models, dict):
        raise InputError(f"{where}: datasets and models must be mappings of names")
    both = sorted(set(datasets) & set(models))
    if both:
        raise InputError(f"{where}: {both[0]!r} names both a dataset and a model")
    _check_items(datasets, models, inputs, where)

    table = _check_keys(merged["table"], TABLE_KEYS, _where(where, "table"))
    columns = _columns(table, datasets, where)
    extra = list(table.get("extra") or [])
    bad = [e for e in extra if e not in EXTRAS]
    if bad:
        raise InputError(f"{_where(where, 'table', 'extra')}: unknown {bad[0]!r} (known: {', '.join(EXTRAS)})")
    rows = _rows(table, columns, models, datasets, extra, where)
    if not rows:
        raise InputError(f"{_where(where, 'table')}: no rows")
    if len({r.label for r in rows}) != len(rows):
        raise InputError(f"{_where(where, 'table', 'rows')}: a label is given twice")
    report = _check_keys(merged.get("report") or {}, {"stats"}, _where(where, "report"))
    for name in report.get("stats") or []:
        if name not in datasets or not ("generate" in datasets[name] or "clean_of" in datasets[name]):
            raise InputError(f"{_where(where, 'report', 'stats')}: {name!r} is no generated dataset")
    conclusions = merged.get("conclusions") or []
    _check_conclusions(conclusions, {r.label for r in rows}, table, where)
    limit = table.get("limit")
    seeds = merged.get("seeds", 1)
    if not isinstance(seeds, int) or isinstance(seeds, bool) or seeds < 1:
        raise InputError(f"{_where(where, 'seeds')}: must be a whole number >= 1, got {seeds!r}")
    return Spec(seeds=seeds,
                name=str(merged["name"]), title=str(merged.get("title") or merged["name"]), scale=scale, scales=names,
                raw=merged, inputs={str(k): str(v) for k, v in inputs.items()}, datasets=datasets, models=models,
                protocol=str(table.get("protocol") or "paper"), columns=columns, rows=rows, extra=extra,
                limit=int(limit) if limit is not None else None, digits=int(table.get("digits", 3)),
                conclusions=list(conclusions), paper=dict(merged.get("paper") or {}), path=where)



def _check_items(datasets: dict, models: dict, inputs: dict, where: str) -> None:
    """Each dataset and model entry: one kind, its fields' types, references and inputs declared, no cycles."""
    for name, d in datasets.items():
        d = _check_keys(d, set(DATASET_KINDS) | {"note"}, _where(where, "datasets", name))
        kinds = [k for k in DATASET_KINDS if k in d]
        if len(kinds) != 1:
            raise InputError(f"{_where(where, 'datasets', name)}: give exactly one of {', '.join(DATASET_KINDS)}")
        if "generate" in d and not isinstance(d["generate"], dict):
            raise InputError(f"{_where(where, 'datasets', name, 'generate')}: expected a mapping of generate options")
        if "generate" in d:
            from ..generate.config import GenerateConfig

            GenerateConfig.check_keys(d["generate"], _where(where, "datasets", name, "generate"))
        if "clean_of" in d and (d["clean_of"] not in datasets or "generate" not in datasets[d["clean_of"]]):
            raise InputError(f"{_where(where, 'datasets', name)}: clean_of names no generated dataset: {d['clean_of']!r}")
    for name, m in models.items():
        m = _check_keys(m, set(MODEL_KINDS) | {"note", "model"}, _where(where, "models", name))
        if "model" in m and "checkpoint" not in m:
            raise InputError(f"{_where(where, 'models', name)}: 'model' (the network a checkpoint must be) "
                             "goes with checkpoint")
        kinds = [k for k in MODEL_KINDS if k in m]
        if len(kinds) != 1:
            raise InputError(f"{_where(where, 'models', name)}: give exactly one of {', '.join(MODEL_KINDS)}")
        if "network" in m and m["network"] not in ABSENT_NETWORKS:
            raise InputError(f"{_where(where, 'models', name)}: network is for networks this version lacks "
                             f"({', '.join(ABSENT_NETWORKS)}); build others with train")
        for kind in ("train", "distill"):
            if kind in m and not isinstance(m[kind], dict):
                raise InputError(f"{_where(where, 'models', name, kind)}: expected a mapping of config fields")
    known = set(datasets) | set(models)
    for section, items in (("datasets", datasets), ("models", models)):
        for name, item in items.items():
            missing = sorted(refs(item) - known)
            if missing:
                raise InputError(f"{_where(where, section, name)}: @{missing[0]} names no dataset or model")
            undeclared = sorted(input_names(item) - set(inputs))
            if undeclared:
                raise InputError(f"{_where(where, section, name)}: ${{{undeclared[0]}}} is not declared under inputs")
    _check_cycles({**{n: refs(d) for n, d in datasets.items()}, **{n: refs(m) for n, m in models.items()}}, where)



def _columns(table: dict, datasets: dict, where: str) -> list[Column]:
    """The table's columns (a name, or a name with a dataset and split)."""
    cols = table.get("columns") or ["Total"]
    columns = []
    for i, c in enumerate(cols):
        if isinstance(c, str):
            columns.append(Column(c))
        else:
            c = _check_keys(c, {"name", "dataset", "split"}, _where(where, "table", "columns", i))
            if "name" not in c:
                raise InputError(f"{_where(where, 'table', 'columns', i)}: missing 'name'")
            if c.get("dataset") is not None and c["dataset"] not in datasets:
                raise InputError(f"{_where(where, 'table', 'columns', i)}: dataset {c['dataset']!r} is not defined")
            split = c.get("split") or ("Total" if c.get("dataset") is not None else None)
            columns.append(Column(str(c["name"]), c.get("dataset"), split))
    if len({c.name for c in columns}) != len(columns):
        raise InputError(f"{_where(where, 'table', 'columns')}: a column name is given twice")
    return columns


def _rows(table: dict, columns: list[Column], models: dict, datasets: dict, extra: list, where: str) -> list[Row]:
    """The table's rows: a label, one of model or method, datasets defined, the paper's values per column."""
    rows = []
    for i, r in enumerate(table.get("rows") or []):
        r = _check_keys(r, ROW_KEYS, _where(where, "table", "rows", i))
        if "label" not in r:
            raise InputError(f"{_where(where, 'table', 'rows', i)}: missing 'label'")
        if ("model" in r) == ("method" in r):
            raise InputError(f"{_where(where, 'table', 'rows', i)}: give one of model (a name) or method (sgbm, predictions:DIR)")
        if r.get("model") is not None and r["model"] not in models:
            raise InputError(f"{_where(where, 'table', 'rows', i)}: model {r['model']!r} is not defined")
        for key in ("dataset", "built_from"):
            if r.get(key) is not None and r[key] not in datasets:
                raise InputError(f"{_where(where, 'table', 'rows', i)}: {key} {r[key]!r} is not defined")
        if r.get("dataset") is None and any(c.dataset is None for c in columns):
            raise InputError(f"{_where(where, 'table', 'rows', i)}: missing 'dataset' (a column takes the row's)")
        if extra and r.get("built_from") is None:
            raise InputError(f"{_where(where, 'table', 'rows', i)}: the table has {', '.join(extra)}: "
                             "name the generated dataset in built_from")
        paper = r.get("paper") or {}
        if not isinstance(paper, dict):
            raise InputError(f"{_where(where, 'table', 'rows', i, 'paper')}: expected {{column: [EPE, outlier rate]}}")
        for col, vals in paper.items():
            if col not in {c.name for c in columns} | set(EXTRAS):
                raise InputError(f"{_where(where, 'table', 'rows', i, 'paper')}: no column {col!r}")
            if col in EXTRAS:
                if not isinstance(vals, (int, float)):
                    raise InputError(f"{_where(where, 'table', 'rows', i, 'paper', col)}: expected a number")
            elif not (isinstance(vals, list) and len(vals) == 2):
                raise InputError(f"{_where(where, 'table', 'rows', i, 'paper', col)}: expected [EPE, outlier rate]")
        rows.append(Row(str(r["label"]), r.get("model"), r.get("method"), r.get("dataset"),
                        {k: list(v) if isinstance(v, list) else v for k, v in paper.items()},
                        r.get("built_from"), r.get("note")))
    return rows


def _check_conclusions(conclusions: list, labels: set[str], table: dict, where: str) -> None:
    """Each conclusion names two row labels and a metric the table's protocol reports."""
    for i, c in enumerate(conclusions):
        c = _check_keys(c, {"says", "better", "than", "column", "metric"}, _where(where, "conclusions", i))
        for key in ("says", "better", "than"):
            if key not in c:
                raise InputError(f"{_where(where, 'conclusions', i)}: missing '{key}'")
        for key in ("better", "than"):
            if c[key] not in labels:
                raise InputError(f"{_where(where, 'conclusions', i)}: {key} names no row label: {c[key]!r}")
        if c.get("metric", "epe") != "epe":
            from ..stereo.protocols import get_protocol

            outlier = get_protocol(str(table.get("protocol") or "paper")).outlier_key
            if c["metric"] != outlier:
                raise InputError(f"{_where(where, 'conclusions', i)}: metric {c['metric']!r}: the table's protocol "
                                 f"reports epe and {outlier}")


def _check_cycles(graph: dict[str, set[str]], where: str) -> None:
    state: dict[str, int] = {}

    def visit(node: str, trail: list[str]) -> None:
        if state.get(node) == 2:
            return
        if state.get(node) == 1:
            cycle = trail[trail.index(node):] + [node]
            raise InputError(f"{where}: a cycle: {' -> '.join(cycle)}")
        state[node] = 1
        for nxt in sorted(graph.get(node, ())):
            visit(nxt, trail + [node])
        state[node] = 2

    for node in sorted(graph):
        visit(node, [])


def parse_inputs(pairs: list[str], file: str | None = None) -> dict[str, str]:
    """``NAME=PATH`` pairs (and a YAML mapping file) into a mapping; later ones win."""
    out: dict[str, str] = {}
    if file:
        p = Path(file)
        if not p.is_file():
            raise InputError(f"inputs file not found: {p}")
        data = yaml.safe_load(p.read_text()) or {}
        if not isinstance(data, dict):
            raise InputError(f"{p}: expected a mapping NAME: PATH")
        out.update({str(k): str(v) for k, v in data.items()})
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep or not name or not value:
            raise InputError(f"--input takes NAME=PATH, got {pair!r}")
        out[name] = value
    return out
