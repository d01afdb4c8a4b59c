"""Where samples are rendered: in this process, in a pool of local worker processes, or as Ray tasks.
Executors only compute; the driver commits what comes back."""

from __future__ import annotations

import os
import time
from concurrent.futures import Future
from pathlib import Path
from typing import Any


from ..errors import InputError
from ..sources import open_source
from .config import GenerateConfig
from .plan import PlannedSample, _resolve_quietly
from .sample import render_sample


# Worker processes keep their source open between samples.
_worker_source: dict[str, Any] = {}


def make_labeler(spec: str):
    """The pseudo-ground-truth labeler for ``--pseudo-gt METHOD`` (a checkpoint file or sgbm[:options])."""
    from ..io.store import sha256_file
    from types import SimpleNamespace

    from ..sources.pseudo import PseudoLabeler
    from ..stereo.methods import open_method

    method = open_method(spec)

    def predict(left, right, ndisp):
        pair = SimpleNamespace(left=left, right=right, meta={"ndisp": ndisp} if ndisp else {}, id="pseudo-gt")
        return method.predict(pair).disparity

    record: dict[str, Any] = {"method": method.name, "settings": method.to_dict()}
    path = Path(spec).expanduser()
    if path.is_file():
        record["checkpoint"] = str(path)
        record["checkpoint_sha256"] = sha256_file(path)
    return PseudoLabeler(predict, record)


def open_config_source(config: GenerateConfig):
    labeler = make_labeler(config.pseudo_gt) if config.pseudo_gt else None
    return open_source(config.source, config.seed, labeler=labeler)


def _work(config: GenerateConfig, item: PlannedSample):
    """Render one sample in a worker (pool process or Ray task), one thread, source kept open."""
    import torch

    torch.set_num_threads(1)
    key = (config.source, config.seed, config.pseudo_gt)
    if _worker_source.get("key") != key:
        _worker_source.update(key=key, source=open_config_source(config))
    return render_sample(config, item, _worker_source["source"].get(item.source_index))


def _watch_parent(parent: int) -> None:
    while True:
        if os.getppid() != parent:  # the driver died (reparented): stop rendering for nobody
            os._exit(1)
        time.sleep(0.5)


def _pool_worker_init(parent: int) -> None:
    import signal
    import threading

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the driver's to handle: it terminates us
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()


class _InlineExecutor:
    """Render in this process, one sample at a time."""

    name = "inline"

    def __init__(self, config: GenerateConfig, source) -> None:
        self.config, self.source, self.capacity = config, source, 1

    def submit(self, item: PlannedSample) -> Future:
        fut: Future = Future()
        try:
            fut.set_result(render_sample(self.config, item, self.source.get(item.source_index)))
        except InputError as exc:
            fut.set_exception(exc)
        return fut

    def ahead(self, item: PlannedSample) -> None:
        """Start building the light model of ``item``, the sample rendered next, in a background thread:
        the light model is NumPy and the renders leave the second core idle, so the two overlap."""
        cfg, cond = self.config, item.condition
        if cfg.data_mode == "diffusion" or (cfg.renderer != "analytic" and "sun" not in cond.lights):
            return
        from ..media.light import prefetch_light

        prefetch_light(_resolve_quietly(cond), cond.depth_m, cond.sun_zenith_deg)

    def close(self, cancel: bool = False) -> None:
        pass


class _PoolExecutor:
    """Local worker processes (spawned; they ignore SIGINT and exit when the driver dies)."""

    name = "local"

    def __init__(self, config: GenerateConfig, todo: int) -> None:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        self.config = config
        self.capacity = max(1, min(config.workers, todo))
        self.pool = ProcessPoolExecutor(self.capacity, mp_context=mp.get_context("spawn"),
                                        initializer=_pool_worker_init, initargs=(os.getpid(),))

    def submit(self, item: PlannedSample) -> Future:
        return self.pool.submit(_work, self.config, item)

    def close(self, cancel: bool = False) -> None:
        if cancel:
            for proc in list(getattr(self.pool, "_processes", {}).values()):
                proc.terminate()  # running renders are abandoned; their claims die with this process
        self.pool.shutdown(wait=not cancel, cancel_futures=cancel)


def _check_ray_address(address: str) -> None:
    import socket

    if address == "auto":
        return
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise InputError(f"--ray-address must be HOST:PORT (or ray://HOST:PORT, or auto), got {address!r}")
    try:
        socket.create_connection((host, int(port)), timeout=5).close()
    except OSError as exc:
        raise InputError(f"no Ray cluster answers at {address} ({exc.strerror or exc}); "
                         "start one with 'ray start --head' or drop --ray-address for a local one") from None


class _RayExecutor:
    """Samples as Ray tasks: one CPU each, retried by Ray when a worker or node is lost."""

    name = "ray"
    MAX_RETRIES = 3

    def __init__(self, config: GenerateConfig, ray_address: str | None) -> None:
        import ray

        self.ray = ray
        self.started_here = not ray.is_initialized()
        if self.started_here:
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                      "logging_level": "ERROR", "configure_logging": True}
            if ray_address:
                kwargs["address"] = ray_address
            else:  # a local cluster of --workers CPUs
                kwargs["num_cpus"] = config.workers
            try:
                ray.init(**kwargs)
            except Exception as exc:  # noqa: BLE001 - Ray raises bare Exceptions (e.g. a node timed out at start-up)
                where = f"the Ray cluster at {ray_address}" if ray_address else "a local Ray node"
                first = (str(exc).splitlines() or [type(exc).__name__])[0]
                raise InputError(f"could not start {where}: {first}; nothing was rendered: try again, or use "
                                 "--executor local") from None
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.capacity = max(1, cpus if ray_address else config.workers)
        self.config = config
        self.remote = ray.remote(num_cpus=1, max_retries=self.MAX_RETRIES)(_work)
        self.refs: list[Any] = []

    def submit(self, item: PlannedSample) -> Future:
        ref = self.remote.remote(self.config, item)
        self.refs.append(ref)
        fut = ref.future()
        fut.add_done_callback(lambda _f, r=ref: self.refs.remove(r) if r in self.refs else None)
        return fut

    def close(self, cancel: bool = False) -> None:
        if cancel:
            for ref in list(self.refs):
                try:
                    self.ray.cancel(ref, force=True)
                except Exception:  # noqa: BLE001 - a task that has just finished cannot be cancelled
                    pass
        if self.started_here:
            self.ray.shutdown()


def make_executor(config: GenerateConfig, source, todo: int, ray_address: str | None = None):
    if config.executor == "ray":
        return _RayExecutor(config, ray_address)
    if config.workers == 1:
        return _InlineExecutor(config, source)
    return _PoolExecutor(config, todo)


def _require_ray() -> None:
    try:
        import ray  # noqa: F401
    except ImportError:
        raise InputError("--executor ray needs Ray: pip install -e '.[ray]' (or pip install 'ray>=2.9')") from None
