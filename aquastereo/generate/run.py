"""The driver: opens the store, sets damage aside, claims and commits samples as the executor returns
them, reports."""

from __future__ import annotations

import dataclasses
import os
import sys
import time
from concurrent.futures import Future
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError, RunError
from ..io.store import ClaimState, DatasetStore
from ..sample import StereoSample
from ..versions import package_versions
from .config import GenerateConfig
from .executors import _check_ray_address, _require_ray, make_executor, open_config_source
from .plan import PlannedSample, _announce_provenance, _refuse_idle_sweeps, held_by_prompt, light_at_depth_lines, plan


def _check_sea_surface(first: StereoSample, items: list["PlannedSample"]) -> None:
    """A path-traced veil needs the scene under the sea surface: check the first pair before writing anything."""
    from ..geometry import fill_disparity_holes
    from ..render.mesh import disparity_to_mesh
    from ..render.mitsuba_render import surface_y

    # the mesh render_pair builds (its skirt can reach higher than the bare sheet)
    mesh = disparity_to_mesh(fill_disparity_holes(first.disparity), first.calibration, skirt=True)
    surface_y(mesh, min(it.condition.depth_m for it in items if it.source_index == 0))


def _precheck_source(source, items: list[PlannedSample]) -> None:
    """Refuse a bad source before anything is written: every pair the plan uses is checked (cheaply)."""
    used = sorted({it.source_index for it in items})
    if source.size is None:
        return
    first = source.get(used[0])  # the first pair in full
    disp = first.disparity
    xs = np.broadcast_to(np.arange(disp.shape[1], dtype=np.float32), disp.shape)
    known = np.isfinite(disp)
    if not np.any(xs[known] - disp[known] >= -0.5):
        raise InputError(f"source pair {used[0]} ({first.id}): no pixel lands inside the right image "
                         f"(disparity up to {float(np.nanmax(disp)):.0f} px on a {disp.shape[1]} px wide image)")
    for index in used[1:]:
        source.check(index)


def _drive(store: DatasetStore, items: list[PlannedSample], executor, bar, progress: bool) -> int:
    """Claim, render and commit until every planned sample is complete. Returns how many this run rendered."""
    from concurrent.futures import FIRST_COMPLETED, wait

    pending = [it for it in items if it.id not in store.completed_ids()]
    pending.reverse()  # pop() takes them in plan order
    inflight: dict[Future, tuple[PlannedSample, Any]] = {}
    busy: list[PlannedSample] = []
    rendered, waiting_said, failure = 0, False, None
    try:
        while pending or inflight or busy:
            while pending and len(inflight) < executor.capacity and failure is None:
                item = pending.pop()
                try:
                    state, claim = store.claim(item.id)
                except OSError as exc:
                    raise InputError(f"cannot claim sample {item.id} in {store.root}: {exc.strerror or exc}") from None
                if state is ClaimState.DONE:
                    bar.update()
                elif state is ClaimState.BUSY:
                    busy.append(item)
                else:
                    if pending and hasattr(executor, "ahead"):
                        executor.ahead(pending[-1])  # the next one's light model, while this one renders
                    inflight[executor.submit(item)] = (item, claim)
            if not inflight:
                if failure is not None:
                    break
                if busy:  # others are rendering these: wait, and take over any whose holder dies
                    if progress and not waiting_said:
                        bar.write(f"waiting for {len(busy)} samples that another process is rendering")
                        waiting_said = True
                    time.sleep(0.5)
                    pending.extend(reversed(busy))
                    busy.clear()
                continue
            done, _ = wait(list(inflight), timeout=1.0, return_when=FIRST_COMPLETED)
            for fut in done:
                item, claim = inflight.pop(fut)
                try:
                    files, meta, timings = fut.result()
                except InputError as exc:
                    store.release(claim)
                    failure = failure or exc
                    continue
                except Exception as exc:  # noqa: BLE001 - a lost worker (killed, out of memory)
                    store.release(claim)
                    name = type(exc).__name__
                    if name in ("BrokenProcessPool", "WorkerCrashedError", "NodeDiedError", "TaskCancelledError"):
                        raise RunError(f"a worker died while rendering sample {item.id} ({name}); what finished is "
                                       "kept: rerun the same command to resume") from None
                    raise
                try:
                    store.commit(claim, files, meta, {"timings": timings})
                except OSError as exc:
                    raise InputError(f"cannot write sample {item.id} to {store.root}: {exc.strerror or exc}") from None
                rendered += 1
                bar.update()
    finally:
        for _item, claim in inflight.values():
            store.release(claim)
    if failure is not None:
        raise InputError(f"{str(failure).splitlines()[0]} (the samples already complete are kept; "
                         "fix the source and rerun the same command)")
    return rendered


def run_generate(config: GenerateConfig, progress: bool = True) -> DatasetStore:
    """Run the main job: plan, render what the store lacks (with other writers), write the contact sheet."""
    from tqdm import tqdm

    from ..io.contact_sheet import write_contact_sheet
    from ..progress import listening

    source = open_config_source(config)
    items = plan(config, source.size)
    _refuse_idle_sweeps(config, items)
    _precheck_source(source, items)
    if config.veil == "volumetric" and source.size is not None:
        _check_sea_surface(source.get(0), items)
    ray_address = config.ray_address
    if config.executor == "ray":
        _require_ray()
        if ray_address:
            _check_ray_address(ray_address)
    cpus = os.cpu_count() or 1
    if config.workers > cpus and progress:
        print(f"warning: --workers {config.workers} is more than the {cpus} CPUs here; "
              "each worker holds its own renderer (about 1 GB)", file=sys.stderr)
    info = {"command": config.command, "config": dataclasses.asdict(config), "packages": package_versions(),
            "num_samples": len(items)}
    store = DatasetStore.open(config.out, config.identity(), info)
    if progress:
        _announce_provenance(items)
        for line in held_by_prompt(config, items):
            print(line, file=sys.stderr)
        if config.refine is not None:
            from ..diffusion.weights import is_random

            if any(is_random(Path(p).expanduser()) for p in (config.sd, config.controlnet)):
                print("warning: --sd/--controlnet hold RANDOM weights (aquastereo.diffusion.tiny): the refined "
                      "images show that the pipeline runs, not what it makes with trained weights", file=sys.stderr)
    _set_aside_damage(store, {it.id for it in items}, config.verify, progress)
    done = store.completed_ids() & {it.id for it in items}
    todo = len(items) - len(done)
    if store.read_only:
        if todo:
            raise InputError(f"{store.root} is on a read-only file system and lacks {todo} of the {len(items)} "
                             "planned samples: mount it writable, or give another --out")
        if progress:
            print(f"{len(items)} samples complete in {store.root} (read-only: nothing to write)", file=sys.stderr)
            _report_observability(store, {it.id for it in items})
        return store
    if done and progress:
        print(f"resuming: {len(done)} samples already complete, {todo} to go", file=sys.stderr)
    executor = make_executor(config, source, todo, ray_address) if todo else None  # a failed start: one line
    if executor is not None and progress:
        for line in light_at_depth_lines([it for it in items if it.id not in done]):
            print(line, file=sys.stderr)
    bar = tqdm(total=len(items), initial=len(done), desc="generate", unit="pair", disable=not progress,
               file=sys.stderr)
    rendered = 0
    try:
        if executor is not None:
            # Steps within a sample show beside the bar (samples rendered in this process only).
            with listening(lambda step: bar.set_postfix_str(step, refresh=True)):
                rendered = _drive(store, items, executor, bar, progress)
            bar.set_postfix_str("")
    except BaseException:
        if executor is not None:
            executor.close(cancel=True)
        raise
    finally:
        bar.close()  # the bar's line ends before any message that follows
    if executor is not None:
        executor.close()
    try:
        write_contact_sheet(store.root)
    except OSError as exc:
        raise InputError(f"cannot write the contact sheet in {store.root}: {exc.strerror or exc}") from None
    if progress:
        print(f"{len(items)} samples complete in {store.root}, {rendered} rendered by this run "
              f"(contact sheet: {store.root / 'contact_sheet.png'})", file=sys.stderr)
        _report_observability(store, {it.id for it in items})
    return store


def _report_observability(store: DatasetStore, ids: set[str]) -> None:
    """Print the set's observable fraction; warn in one line when it is below WARN_BELOW."""
    from ..check import observability_summary, observability_text
    from ..io.store import read_manifest
    from ..render.observability import WARN_BELOW

    summary = observability_summary([line for line in read_manifest(store.root) if line["id"] in ids])
    print(f"observable: {observability_text(summary)}", file=sys.stderr)
    if summary.get("samples_judged") and summary["pooled_fraction"] < WARN_BELOW:
        print(f"warning: only {100 * summary['pooled_fraction']:.0f} % of the pixels with ground truth show their "
              f"scene above the camera's floor (< {100 * WARN_BELOW:.0f} %): the water hides most of it; "
              "bring the scene nearer (--range-m, --visibility) or use clearer water", file=sys.stderr)


def _set_aside_damage(store: DatasetStore, ids: set[str], verify: bool, progress: bool) -> None:
    """Before resuming, check what the planned samples' lines list (sizes; sha256 with --verify): damaged
    samples are moved to .damaged/ (nothing deleted) and rendered again, said in one line."""
    from ..io.store import DAMAGED, damaged_samples, read_manifest

    damaged = damaged_samples(store.root, [line for line in read_manifest(store.root) if line["id"] in ids], verify)
    if not damaged:
        return
    if store.read_only:
        first = sorted(damaged)[0]
        raise InputError(f"{store.root} is on a read-only file system and {len(damaged)} of its samples are "
                         f"damaged ({first}: {damaged[first]}): mount it writable to set them aside and render "
                         "them again")
    try:
        store.set_aside(damaged)
    except OSError as exc:
        raise InputError(f"cannot move damaged samples aside in {store.root}: {exc.strerror or exc}") from None
    if progress:
        first = sorted(damaged)[0]
        print(f"{len(damaged)} damaged sample{'s' if len(damaged) > 1 else ''} ({first}: {damaged[first]}"
              f"{', ...' if len(damaged) > 1 else ''}) moved to {store.root / DAMAGED}; rendering again",
              file=sys.stderr)
