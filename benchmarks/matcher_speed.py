"""Forward speed of the matcher: seconds per forward (no grad), peak RSS and parameter count.

    python benchmarks/matcher_speed.py --variant igev --height 384 --width 736 --iters 32 [--threads 2]
        [--amp bf16|fp16] [--compile] [--compare-official PATH_TO_IGEV_PLUSPLUS_CHECKOUT]

One warm-up forward, then the median of three. The last line printed is JSON.
Random weights and a random pair: speed does not depend on them.

``--compare-official PATH`` builds the official IGEV++ (``core/igev_stereo.py`` of
a local checkout of gangweix/IGEV-plusplus, the user's; nothing of it is in this
repository) with its evaluation defaults, gives it the same random weights as
ours (official keys, mapped by :mod:`aquastereo.stereo.models.official`) and the
same pair (times 255, its input range), and times the two alternately in this
process: the JSON gains ``official_forward_s``, ``ratio`` (ours / official) and
``max_abs_diff_px`` between the two disparities. Its MobileNetV2 is built
without downloading weights (timm's ``pretrained`` forced off).

``--memory`` (with ``--compare-official``) measures peak memory instead: each
model runs one forward in a process of its own (this script again), and the
JSON gives each one's peak RSS, its RSS just before the forward, and the ratio
of the peaks (ours / official). The official model's process builds ours only
to copy its weights, and lets it go before the forward.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import statistics
import sys
import time


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--variant", default="igev", help="a preset: igev, small, resnet+dinov2, vgg19+dinov2, aquastereo, ...")
    p.add_argument("--height", type=int, default=384)
    p.add_argument("--width", type=int, default=736)
    p.add_argument("--iters", type=int, default=None, help="GRU updates (default: the preset's test_iters)")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--device", default="cpu", help="cpu or cuda")
    p.add_argument("--batch", type=int, default=1)
    p.add_argument("--amp", choices=("bf16", "fp16"), default=None,
                   help="autocast our model to bfloat16 / float16 (the official model stays float32)")
    p.add_argument("--compile", action="store_true",
                   help="our update block through torch.compile (Inductor, frozen weights); the warm-up pays the compile")
    p.add_argument("--compare-official", metavar="PATH", default=None,
                   help="a checkout of gangweix/IGEV-plusplus: time its model beside ours (igev only)")
    p.add_argument("--memory", action="store_true",
                   help="with --compare-official: peak RSS of one forward of each model, each in its own process")
    p.add_argument("--child", choices=("ours", "official"), default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.compare_official and args.variant != "igev":
        p.error("--compare-official needs --variant igev (the official model is IGEV++)")
    if args.memory and not args.compare_official:
        p.error("--memory needs --compare-official PATH")
    if args.memory and args.child is None:
        return _memory(argv if argv is not None else sys.argv[1:])

    import torch

    from aquastereo.stereo.models import build_model, count_parameters

    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = build_model(args.variant, pretrained=False).to(args.device).eval()
    iters = args.iters or model.config.test_iters
    left = torch.rand(args.batch, 3, args.height, args.width, device=args.device)
    right = torch.rand(args.batch, 3, args.height, args.width, device=args.device)
    from aquastereo.stereo.models.inference import AMP

    amp = AMP.get(args.amp)
    if args.compile:
        from aquastereo.stereo.models.inference import compile_update

        compile_update(model, torch.device(args.device))
    official = _official(args.compare_official, model, args.device) if args.compare_official else None
    if args.child is not None:  # --memory: one forward of one model, in this process
        import gc

        run = (lambda: model(left, right, iters=iters)) if args.child == "ours" else \
            (lambda: _official_forward(official, left, right, iters))
        if args.child == "official":
            del model
        else:
            del official
        gc.collect()
        before = _rss_mb()
        with torch.no_grad():
            run()
        print(json.dumps({"model": args.child, "rss_before_forward_mb": round(before, 1),
                          "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)}))
        return 0
    outputs = {}

    def timed(name, run) -> float:
        if args.device.startswith("cuda"):
            torch.cuda.synchronize()
        t = time.perf_counter()
        with torch.no_grad():
            outputs[name] = run()
        if args.device.startswith("cuda"):
            torch.cuda.synchronize()
        return time.perf_counter() - t

    def ours():
        with torch.autocast(args.device.split(":")[0], dtype=amp, enabled=amp is not None):
            return model(left, right, iters=iters).float()

    def theirs():
        return _official_forward(official, left, right, iters)

    warm = timed("ours", ours)
    if official is not None:
        timed("official", theirs)
    times, official_times = [], []
    for _ in range(3):  # alternate, so that both see the same machine
        times.append(timed("ours", ours))
        if official is not None:
            official_times.append(timed("official", theirs))
    result = {
        "variant": args.variant, "height": args.height, "width": args.width, "batch": args.batch, "iters": iters,
        "device": args.device, "threads": torch.get_num_threads(), "warmup_s": round(warm, 4),
        "forward_s": round(statistics.median(times), 4), "forward_s_all": [round(t, 4) for t in times],
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "parameters": count_parameters(model), "trainable_parameters": count_parameters(model, True),
        "torch": torch.__version__, "machine": platform.machine(), "amp": args.amp, "compile": args.compile,
    }
    if official is not None:
        result["official_forward_s"] = round(statistics.median(official_times), 4)
        result["official_forward_s_all"] = [round(t, 4) for t in official_times]
        result["ratio"] = round(result["forward_s"] / result["official_forward_s"], 4)
        result["max_abs_diff_px"] = float((outputs["ours"] - outputs["official"]).abs().max())
    if args.device.startswith("cuda"):
        result["peak_cuda_mb"] = round(torch.cuda.max_memory_allocated() / 2**20, 1)
        result["gpu"] = torch.cuda.get_device_name()
    print(json.dumps(result))
    return 0


def _rss_mb() -> float:
    """This process's resident memory now (MB; Linux)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2**20


def _memory(argv: list[str]) -> int:
    """Run one forward of each model in a process of its own; print their peaks and the ratio (JSON)."""
    import subprocess

    rows = {}
    for who in ("ours", "official"):
        out = subprocess.run([sys.executable, __file__, *argv, "--child", who], capture_output=True, text=True)
        if out.returncode != 0:
            raise SystemExit(f"--memory: the {who} process failed: {out.stderr.strip().splitlines()[-1:]}")
        rows[who] = json.loads(out.stdout.strip().splitlines()[-1])
        print(f"  {who}: {rows[who]}", file=sys.stderr, flush=True)
    print(json.dumps({"ours": rows["ours"], "official": rows["official"],
                      "peak_rss_ratio": round(rows["ours"]["peak_rss_mb"] / rows["official"]["peak_rss_mb"], 4),
                      "forward_rss_ratio": round((rows["ours"]["peak_rss_mb"] - rows["ours"]["rss_before_forward_mb"])
                                                 / (rows["official"]["peak_rss_mb"]
                                                    - rows["official"]["rss_before_forward_mb"]), 4)}))
    return 0


def _official(path: str, ours, device: str):
    """The official IGEV++ from a local checkout, evaluation defaults, holding our model's weights."""
    import argparse as ap
    from pathlib import Path

    import torch

    from aquastereo.stereo.models.official import official_key
    from aquastereo.compat import import_timm

    root = Path(path).expanduser().resolve()
    if not (root / "core" / "igev_stereo.py").is_file():
        raise SystemExit(f"--compare-official: {root} has no core/igev_stereo.py (a gangweix/IGEV-plusplus checkout?)")
    timm = import_timm()
    create = timm.create_model

    def create_offline(name, pretrained=False, **kw):
        m = create(name, pretrained=False, **kw)  # no hub: the weights come from ours
        if not hasattr(m, "act1"):  # timm >= 0.9 folds the stem's activation into bn1 (BatchNormAct2d)
            m.act1 = torch.nn.Identity()
        return m

    timm.create_model = create_offline
    sys.path.insert(0, str(root))
    try:
        from core.igev_stereo import IGEVStereo  # the user's checkout
    finally:
        sys.path.remove(str(root))
    args = ap.Namespace(hidden_dims=[128] * 3, corr_levels=2, corr_radius=4, n_downsample=2, n_gru_layers=3,
                        max_disp=768, s_disp_range=48, m_disp_range=96, l_disp_range=192, s_disp_interval=1,
                        m_disp_interval=2, l_disp_interval=4, mixed_precision=False, precision_dtype="float32")
    model = IGEVStereo(args)
    timm.create_model = create
    mine = ours.state_dict()
    state = {}
    for key, value in model.state_dict().items():
        ours_key = official_key(key)
        if ours_key is None:  # an alias (the same BatchNorm under two names): take its twin's value
            ours_key = official_key(key.replace(".norm3.", ".downsample.1."))
        state[key] = mine[ours_key].clone()
    model.load_state_dict(state, strict=True)
    return model.to(device).eval()


def _official_forward(model, left, right, iters):
    import torch.nn.functional as F

    h, w = left.shape[-2:]
    ph, pw = (-h) % 32, (-w) % 32
    pad = (pw // 2, pw - pw // 2, ph // 2, ph - ph // 2)  # as ours pads
    lp = F.pad(left * 255.0, pad, mode="replicate")
    rp = F.pad(right * 255.0, pad, mode="replicate")
    disp = model(lp, rp, iters=iters, test_mode=True)
    return disp[..., pad[2]: disp.shape[-2] - pad[3], pad[0]: disp.shape[-1] - pad[1]].float()


if __name__ == "__main__":
    sys.exit(main())
