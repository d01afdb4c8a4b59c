"""Run an experiment spec: every step cached by the hash of its resolved config.

Layout of a run directory::

    RUN_DIR/experiment.json        the spec as resolved for the scale, inputs, package versions
    RUN_DIR/steps/data-NAME-HASH/  a generated dataset store (generate resumes it when interrupted)
    RUN_DIR/steps/model-NAME-HASH/ a training or distillation run (resumed from last.state.pt)
    RUN_DIR/steps/eval-HASH.json   one evaluation (a model or method on a dataset, all its splits)
    RUN_DIR/results.json           the table's cells (deterministic: no timings)
    RUN_DIR/timings.json           seconds per step of the last run
    RUN_DIR/report.{md,tex,csv}    see :mod:`.report`

A step's hash covers its own resolved config and the hashes of the steps it
uses, so changing one model retrains that model and what depends on it,
and re-evaluates only their rows. A finished step writes ``done.json``
(or its evaluation file) last; anything without it is redone or resumed.
"""

from __future__ import annotations

import hashlib
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from .spec import ABSENT_NETWORKS, INPUT, REF, Spec, input_names, refs

CODE_VERSION = 12  # part of every step's hash: bumped when a step's meaning changes, so old caches are not reused (what each bump changed: CHANGELOG.md)


def stable_hash(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:12]


@dataclass
class Step:
    kind: str  # data | model
    name: str
    config: dict[str, Any]
    deps: set[str] = field(default_factory=set)
    hash: str = ""
    not_run: str | None = None
    path: Path | None = None  # the store folder or the checkpoint file
    spec: str | None = None  # for datasets: the loader spec
    seconds: float = 0.0
    cached: bool = False


def _substitute(value: Any, fn) -> Any:
    if isinstance(value, str):
        return fn(value)
    if isinstance(value, dict):
        return {k: _substitute(v, fn) for k, v in value.items()}
    if isinstance(value, list):
        return [_substitute(v, fn) for v in value]
    return value


def _write_json(path: Path, obj: Any) -> None:
    """A step's record, written whole or not at all (a half-written done.json would pass for done)."""
    from ..io.store import atomic_write_bytes, dumps_strict

    atomic_write_bytes(path, (dumps_strict(obj, indent=1) + "\n").encode())


def versions() -> dict[str, str]:
    """What experiment.json records: generate's package list plus the learning stack."""
    from ..versions import LEARNING, package_versions

    return package_versions(LEARNING)


class Runner:
    def __init__(self, spec: Spec, run_dir: str | Path, inputs: dict[str, str], strict: bool = False,
                 progress: bool = True, log=None) -> None:
        self.spec, self.run_dir, self.strict, self.progress = spec, Path(run_dir), strict, progress
        self.inputs = inputs
        unknown = sorted(set(inputs) - set(spec.inputs))
        if unknown:
            raise InputError(f"--input {unknown[0]}: the spec declares no such input "
                             f"(it has: {', '.join(spec.inputs) or 'none'})")
        self.log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
        self.steps: dict[str, Step] = {}
        self.timings: dict[str, float] = {}
        self._plan()

    # -- planning --------------------------------------------------------------------------------

    def _missing_inputs(self, value: Any) -> list[str]:
        return sorted(n for n in input_names(value) if n not in self.inputs)

    def _fill_inputs(self, value: Any) -> Any:
        return _substitute(value, lambda s: INPUT.sub(lambda m: self.inputs.get(m.group(1), m.group(0)), s))

    def _plan(self) -> None:
        spec = self.spec
        for name, d in spec.datasets.items():
            self.steps[name] = Step("data", name, d, refs(d) | ({d["clean_of"]} if "clean_of" in d else set()))
        self.replicas: dict[str, list[str]] = {}
        for name, m in spec.models.items():
            self.steps[name] = Step("model", name, m, refs(m))
            if spec.seeds > 1 and "train" in m:  # the same training with other seeds, to measure its spread
                base = int((m["train"] or {}).get("seed", 0))
                self.replicas[name] = [name]
                for k in range(1, spec.seeds):
                    other = {**m, "train": {**m["train"], "seed": base + k}}
                    self.steps[f"{name}#seed{base + k}"] = Step("model", f"{name}#seed{base + k}", other, refs(other))
                    self.replicas[name].append(f"{name}#seed{base + k}")
        for name in self._order():
            step = self.steps[name]
            missing = self._missing_inputs(step.config)
            blocked = [d for d in sorted(step.deps) if self.steps[d].not_run]
            if missing:
                step.not_run = f"missing input {missing[0]} (--input {missing[0]}=PATH: {spec.inputs[missing[0]]})"
            elif blocked:
                step.not_run = f"needs {blocked[0]}, not run: {self.steps[blocked[0]].not_run}"
            config = self._fill_inputs(step.config)
            deps_hash = {d: self.steps[d].hash for d in sorted(step.deps)}
            step.hash = stable_hash({"v": CODE_VERSION, "kind": step.kind, "config": config, "deps": deps_hash})
            self._locate(step, config)
        self._validate_configs()
        self._check_given_roots()

    def _check_given_roots(self) -> None:
        """A dataset the user names whole (``spec: "${NAME}"``, given as ``--input NAME=LOADER:ROOT``) must
        open: a root its loader cannot read is bad input. (A root put into the spec's own loader spec, as
        ``uwstereo:${uwstereo}``, that is absent leaves its rows not run, unless --strict.)"""
        from ..stereo.datasets import open_dataset

        for step in self.steps.values():
            if step.kind != "data" or step.not_run or "spec" not in step.config:
                continue
            if not INPUT.fullmatch(str(step.config["spec"]).strip()):
                continue
            try:
                open_dataset(self._fill_inputs(step.config["spec"]))
            except InputError as exc:
                raise InputError(f"--input for dataset {step.name}: {str(exc).splitlines()[0]}") from None

    def _order(self) -> list[str]:
        done, order = set(), []

        def visit(n):
            if n in done:
                return
            done.add(n)
            for d in sorted(self.steps[n].deps):
                visit(d)
            order.append(n)

        for n in self.steps:  # the spec refuses cycles, so this terminates
            visit(n)
        return order

    def _locate(self, step: Step, config: dict[str, Any]) -> None:
        steps = self.run_dir / "steps"
        if step.kind == "data":
            if "generate" in config:
                step.path = steps / f"data-{step.name}-{step.hash}"
                step.spec = f"aquastereo:{step.path}"
            elif "clean_of" in config:
                parent = self.steps[config["clean_of"]]
                step.path = parent.path
                step.spec = f"aquastereo-clean:{parent.path}"
            else:
                step.spec = config["spec"]
        else:
            if "network" in config:
                step.not_run = step.not_run or (f"network {ABSENT_NETWORKS[config['network']]} is not part of "
                                                "this version of AquaStereo")
            elif "checkpoint" in config:
                step.path = Path(config["checkpoint"])
                if not step.not_run and not step.path.is_file():
                    step.not_run = f"missing checkpoint {step.path}"
                elif not step.not_run and "model" in config:
                    self._check_network(step, config["model"])
            else:
                step.path = steps / f"model-{step.name}-{step.hash}" / "final.safetensors"

    def _check_network(self, step: Step, expected: dict[str, Any]) -> None:
        """A checkpoint named as a given network must be one: a mismatch is a bad spec (exit 2)."""
        from ..stereo.checkpoint import checkpoint_doc
        from ..stereo.models.build import resolve
        from ..stereo.models.config import ModelConfig

        where = f"{self.spec.path}: models.{step.name}"
        want = resolve(ModelConfig.from_dict(expected, f"{where}.model"))
        doc = checkpoint_doc(step.path)
        have = resolve(ModelConfig.from_dict(doc["model"], f"{step.path}: model"))
        weights = {"weights", "backbone_weights", "dino_weights", "x3d_weights", "dino_registers"}
        a, b = want.to_dict(), have.to_dict()
        diff = sorted(k for k in set(a) | set(b) if k not in weights and a.get(k) != b.get(k))
        if diff:
            raise InputError(f"{where}: checkpoint {step.path} is not the named network (differs in "
                             f"{', '.join(f'{k}: {b.get(k)!r} vs {a.get(k)!r}' for k in diff[:3])})")

    def _resolve_refs(self, value: Any) -> Any:
        def one(s: str) -> str:
            def sub(m):
                dep = self.steps[m.group(1)]
                return dep.spec if dep.kind == "data" else str(dep.path)
            return REF.sub(sub, s)
        return _substitute(value, one)

    def _validate_configs(self) -> None:
        """Bad training configs are bad specs: refused before anything runs."""
        import dataclasses

        from ..stereo.train import TrainConfig

        for step in self.steps.values():
            if step.kind != "model" or step.not_run:
                continue
            where = f"{self.spec.path}: models.{step.name}"
            if "train" in step.config:
                cfg = self._resolve_refs(self._fill_inputs(step.config["train"]))
                TrainConfig.from_dict({**cfg, "out": "unused"}, where=f"{where}.train")
            elif "distill" in step.config:
                from ..distill.perturb import PerturbConfig
                from ..distill.trainer import DistillConfig

                cfg = step.config["distill"]
                known = {f.name for f in dataclasses.fields(DistillConfig)} - {"init_checkpoint"}
                unknown = sorted(set(cfg) - known)
                if unknown:
                    raise InputError(f"{where}.distill: unknown fields: {', '.join(unknown)}")
                if "teacher" not in cfg:
                    raise InputError(f"{where}.distill: missing 'teacher'")
                PerturbConfig.from_dict(cfg.get("perturb"), f"{where}.distill.perturb")

    # -- running ---------------------------------------------------------------------------------

    def _build(self, step: Step) -> None:
        config = self._resolve_refs(self._fill_inputs(step.config))
        if step.kind == "data":
            if "generate" not in config:
                return
            done = step.path / "done.json"
            if done.is_file():
                step.cached = True
                return
            from ..generate import GenerateConfig, run_generate

            values = {**config["generate"], "out": str(step.path)}
            command = ["aquastereo", "generate"] + _as_flags(values) + ([] if self.progress else ["--no-progress"])
            self.log(f"experiment: dataset {step.name}: {' '.join(command)}")
            where = f"{self.spec.path}: datasets.{step.name}.generate"
            try:
                cfg = GenerateConfig.from_dict(values, argv=command, where=where)
            except InputError as exc:
                raise InputError(str(exc) if str(exc).startswith(where) else f"{where}: {exc}") from None
            run_generate(cfg, progress=self.progress)
            _write_json(done, {"hash": step.hash, "config": config})
            return
        if "train" not in config and "distill" not in config:
            return
        out = step.path.parent
        done = out / "done.json"
        if done.is_file() and step.path.is_file():
            step.cached = True
            return
        resume = (out / "last.state.pt").is_file()
        if "train" in config:
            from ..stereo.train import TrainConfig, train

            cfg = TrainConfig.from_dict({**config["train"], "out": str(out)}, where=f"models.{step.name}.train")
            self.log(f"experiment: model {step.name}: training {cfg.steps} steps{' (resumed)' if resume else ''}")
            train(cfg, resume=resume, progress=self.progress)
        else:
            from ..distill.trainer import DistillConfig, distill

            cfg = DistillConfig.from_dict({**config["distill"], "out": str(out)}, where=f"models.{step.name}.distill")
            self.log(f"experiment: model {step.name}: distilling {cfg.steps} steps (variant {cfg.variant})"
                     f"{' (resumed)' if resume else ''}")
            distill(cfg, resume=resume, progress=self.progress)
        _write_json(done, {"hash": step.hash, "config": config})

    def _evaluate(self, subject: str, dataset: str) -> dict[str, Any]:
        """One evaluation (cached): ``subject`` a model name or ``method:SPEC``."""
        from ..stereo.datasets import open_dataset
        from ..stereo.evaluate import evaluate
        from ..stereo.methods import open_method
        from ..stereo.protocols import get_protocol, resolve_protocol

        data = self.steps[dataset]
        if data.not_run:
            return {"not_run": f"dataset {dataset}: {data.not_run}"}
        if subject.startswith("method:"):
            method_spec = subject[len("method:"):]
            missing = self._missing_inputs(method_spec)
            if missing:
                return {"not_run": f"missing input {missing[0]} (--input {missing[0]}=PATH)"}
            method_spec = self._fill_inputs(method_spec)
            ident = {"method": method_spec}
        else:
            model = self.steps[subject]
            if model.not_run:
                return {"not_run": f"model {subject}: {model.not_run}"}
            method_spec, ident = str(model.path), {"model": model.hash}
        key = stable_hash({"v": CODE_VERSION, **ident, "dataset": data.hash, "protocol": self.spec.protocol,
                           "limit": self.spec.limit})
        path = self.run_dir / "steps" / f"eval-{key}.json"
        protocol = get_protocol(self.spec.protocol)
        outlier = protocol.outlier_key  # the cells' key of the outlier rate (d1, bad2.0)
        if path.is_file():
            return upgrade_cells(json.loads(path.read_text()), outlier)
        t0 = time.perf_counter()
        try:
            ds = open_dataset(data.spec)
            method = open_method(method_spec)
        except InputError as exc:  # e.g. a dataset root that is not there: the row is not run
            if self.strict:
                raise
            return {"not_run": str(exc)}
        rule = resolve_protocol(self.spec.protocol, ds.name)  # paper: the authors' rule for this dataset
        if rule.outlier_key != outlier:
            raise InputError(f"table protocol {self.spec.protocol} reports {outlier} but dataset {dataset} "
                             f"({ds.name}) is counted under {rule.name}, which reports {rule.outlier_key}: "
                             "give the table one protocol whose outlier test fits all its columns")
        self.log(f"experiment: evaluating {subject} on {dataset} ({len(ds)} pairs, protocol {rule.name})")
        result, _ = evaluate(method, ds, rule, limit=self.spec.limit, progress=self.progress)

        def cell(v: dict[str, Any]) -> dict[str, Any]:
            return {"epe": v["epe"], outlier: v[outlier], "n": v["n"]}

        record = {"splits": {k: cell(v) for k, v in result["splits"].items()}, "total": cell(result["total"])}
        _write_json(path, record)
        self.timings[f"eval {subject} on {dataset}"] = time.perf_counter() - t0
        return record

    def _extras(self, dataset: str) -> dict[str, Any]:
        step = self.steps[dataset]
        if step.not_run or step.path is None:
            return {e: None for e in self.spec.extra}
        from ..check import check_dataset
        from ..io.store import read_manifest

        out: dict[str, Any] = {}
        if "break_px" in self.spec.extra:
            out["break_px"] = check_dataset(step.path).summary()["break_px_mean"]
        if "gen_s" in self.spec.extra:
            times = [line.get("timings", {}).get("total_s") for line in read_manifest(step.path)]
            times = [t for t in times if isinstance(t, (int, float))]
            out["gen_s"] = sum(times) / len(times) if times else None
        return out

    def run(self) -> dict[str, Any]:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        (self.run_dir / "steps").mkdir(exist_ok=True)
        order = self._order()
        needed = self._needed()
        for i, name in enumerate(order, 1):
            step = self.steps[name]
            if name not in needed:
                continue
            if step.not_run:
                self.log(f"experiment: [{i}/{len(order)}] {step.kind} {name}: not run ({step.not_run})")
                continue
            t0 = time.perf_counter()
            self._build(step)
            step.seconds = time.perf_counter() - t0
            self.timings[f"{step.kind} {name}"] = step.seconds
            self.log(f"experiment: [{i}/{len(order)}] {step.kind} {name}: "
                     f"{'cached' if step.cached else f'done in {step.seconds:.0f} s'}")
        cells: dict[str, dict[str, Any]] = {}
        extras: dict[str, dict[str, Any]] = {}
        for row in self.spec.rows:
            subject = row.model if row.model is not None else f"method:{row.method}"
            cells[row.label] = {}
            subjects = self.replicas.get(row.model, [subject]) if row.model is not None else [subject]
            cache: dict[tuple[str, str], dict[str, Any]] = {}
            for col in self.spec.columns:
                dataset = col.dataset or row.dataset
                per_seed = []
                for who in subjects:
                    if (who, dataset) not in cache:
                        cache[who, dataset] = self._evaluate(who, dataset)
                    per_seed.append(self._cell(cache[who, dataset], dataset, col))
                cells[row.label][col.name] = per_seed[0] if len(per_seed) == 1 else seed_cell(per_seed)
            if self.spec.extra:
                extras[row.label] = self._extras(row.built_from)
        stats = {}
        for name in (self.spec.raw.get("report") or {}).get("stats") or []:
            stats[name] = self._appearance(name)
        random = {row.label: found for row in self.spec.rows
                  if (found := self._random_weights([row.model, row.dataset, row.built_from]))}
        results = {"name": self.spec.name, "scale": self.spec.scale, "cells": cells, "extras": extras,
                   **({"random_weights": random} if random else {}),
                   **({"dataset_stats": stats} if stats else {}),
                   "steps": {n: {"kind": s.kind, "hash": s.hash, "not_run": s.not_run} for n, s in self.steps.items()},
                   "seeds": self.spec.seeds,
                   "conclusions": evaluate_conclusions(self.spec, cells, self._column_sources())}
        _write_json(self.run_dir / "results.json", results)
        _write_json(self.run_dir / "timings.json", self.timings)
        return results

    def _random_weights(self, names: list[str | None]) -> list[str]:
        """The datasets behind ``names`` (and everything they were built from) refined with the tiny random
        diffusion weights of :mod:`aquastereo.diffusion.tiny`: a row built on them shows that the pipeline
        runs, not what the method gives, and its report says so."""
        from ..diffusion.weights import is_random

        stack, seen, found = [n for n in names if n], set(), []
        while stack:
            n = stack.pop()
            if n in seen or n not in self.steps:
                continue
            seen.add(n)
            step = self.steps[n]
            if step.kind == "data" and "clean_of" in step.config:
                continue  # the clean views of a refined set are the source's: the refiner made none of it
            stack.extend(step.deps)
            if step.kind != "data" or step.not_run or "generate" not in step.config:
                continue
            gen = self._fill_inputs(step.config)["generate"]
            if gen.get("refine") and any(is_random(Path(str(gen[k])).expanduser()) for k in ("sd", "controlnet")
                                         if gen.get(k)):
                found.append(n)
        return sorted(found)

    @staticmethod
    def _cell(res: dict[str, Any], dataset: str, col) -> dict[str, Any]:
        if "not_run" in res:
            return {"not_run": res["not_run"]}
        split = col.split or col.name
        value = res["total"] if split == "Total" else res["splits"].get(split)
        return (value if value is not None else
                {"not_run": f"dataset {dataset} has no split {split!r} (it has: {', '.join(sorted(res['splits']))})"})

    def _column_sources(self) -> dict[str, str]:
        """Per column: whether its data is rendered by this project's light model (not an independent test)."""
        out = {}
        for col in self.spec.columns:
            step = self.steps.get(col.dataset) if col.dataset else None
            if step is None:
                continue
            rendered = "generate" in step.config or "clean_of" in step.config
            out[col.name] = ("rendered by this project's light model, as the training data: not an independent test"
                             if rendered else "data this project did not render (an independent test)")
        return out

    def _appearance(self, name: str) -> dict[str, float]:
        """Mean Lab, RMS contrast, UCIQE and UIQM of a dataset's pairs (``check --stats``)."""
        from ..check import check_dataset

        step = self.steps[name]
        if step.not_run or step.path is None:
            return {}
        which = "clean" if "clean_of" in step.config else "final"
        realism = check_dataset(step.path, recompute_lr=False, stats=True).realism.get(which, {})
        keys = ("L_mean", "a_mean", "b_mean", "rms_contrast", "uciqe", "uiqm")
        return {k: float(realism[k]) for k in keys if k in realism}

    def _needed(self) -> set[str]:
        """The steps some row (directly or through its dependencies) uses."""
        wanted: set[str] = set()
        for row in self.spec.rows:
            for n in (row.model, row.dataset, row.built_from, *(c.dataset for c in self.spec.columns),
                      *self.replicas.get(row.model, [])):
                if n:
                    wanted.add(n)
        stack, out = list(wanted), set()
        while stack:
            n = stack.pop()
            if n in out:
                continue
            out.add(n)
            stack.extend(self.steps[n].deps)
        return out


#: ``generate``'s switches, written ``--x`` / ``--no-x`` on the command line.
SWITCHES = ("denoise", "lr_module")


def _as_flags(values: dict[str, Any]) -> list[str]:
    """A ``generate`` mapping as the command line that makes the same run (for the log and the record).

    A switch's False is its ``--no-x`` form; ``cross-view`` on/off (YAML's ``on`` is True) is its named
    value; a plain flag's False is its default and is left out.
    """
    args = []
    for key, value in values.items():
        name = str(key).replace("-", "_")
        flag = "--" + name.replace("_", "-")
        if name == "cross_view" and isinstance(value, bool):
            args += [flag, "epipolar" if value else "off"]
        elif name == "lr_module" and value in ("on", "off"):
            args.append(flag if value == "on" else "--no-lr-module")
        elif value is True:
            args.append(flag)
        elif value is False:
            if name in SWITCHES:
                args.append("--no-" + flag[2:])
        elif isinstance(value, list):
            for v in value:
                args += [flag, str(v)]
        elif value is not None:
            args += [flag, str(value)]
    return args


def upgrade_cells(record: dict[str, Any], outlier_key: str) -> dict[str, Any]:
    """An evaluation record (or a table cell) with its outlier rate under ``outlier_key``.

    Records written before protocols declared their key hold every outlier
    rate under ``d1``; under a protocol whose key is another (``bad2.0``) the
    value moves to that key. Anything else is returned as it is. ``bad3.0`` is
    not upgraded: it is the key of the paper's rules, and a ``d1`` written under
    the name ``paper`` before (CODE_VERSION < 9) was KITTI's D1, another test.
    """
    if outlier_key in ("d1", "bad3.0") or not isinstance(record, dict):
        return record
    if "d1" in record and outlier_key not in record and ("epe" in record or "n" in record):
        record = {(outlier_key if k == "d1" else k): v for k, v in record.items()}
    return {k: upgrade_cells(v, outlier_key) if isinstance(v, dict) else v for k, v in record.items()}


def seed_cell(per_seed: list[dict[str, Any]]) -> dict[str, Any]:
    """One table cell from the same model trained with several seeds: the mean of each metric, its spread
    (sample standard deviation over the seeds) and every seed's cell; not run if any seed's is."""
    missing = [c for c in per_seed if "not_run" in c]
    if missing:
        return {"not_run": missing[0]["not_run"]}
    keys = [k for k, v in per_seed[0].items() if isinstance(v, (int, float)) and k != "n"]
    return {**{k: float(np.mean([c[k] for c in per_seed])) for k in keys}, "n": per_seed[0].get("n"),
            "spread": {k: float(np.std([c[k] for c in per_seed], ddof=1)) for k in keys},
            "seeds": per_seed}


def evaluate_conclusions(spec: Spec, cells: dict[str, dict[str, Any]],
                         sources: dict[str, str] | None = None) -> list[dict[str, Any]]:
    """Each of the spec's claims, checked against the measured cells: holds, does not hold, within noise
    (several seeds, and the difference no larger than the rows' spreads combined), or not run."""
    out = []
    for c in spec.conclusions:
        col = c.get("column", "Total")
        metric = c.get("metric", "epe")
        a, b = cells.get(c["better"], {}).get(col, {}), cells.get(c["than"], {}).get(col, {})
        if metric not in a or metric not in b:
            out.append({"says": c["says"], "verdict": "not run", "better": a.get(metric), "than": b.get(metric)})
            continue
        gain = b[metric] - a[metric]
        record = {"says": c["says"], "metric": metric, "column": col, "better": a[metric], "than": b[metric],
                  "rows": [c["better"], c["than"]]}
        if "spread" in a and "spread" in b:
            noise = float(np.hypot(a["spread"][metric], b["spread"][metric]))
            verdict = "holds" if gain > noise else "does not hold" if gain < -noise else "within noise"
            record.update(noise=noise, seeds=len(a.get("seeds") or []))
        else:
            verdict = "holds" if gain > 0 else "does not hold"
        record["verdict"] = verdict
        if sources and col in sources:
            record["column_data"] = sources[col]
        out.append(record)
    return out
