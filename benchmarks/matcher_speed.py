"""Forward speed of the matcher: seconds per forward (no grad), peak RSS and parameter count.

    python benchmarks/matcher_speed.py --variant igev --height 384 --width 736 --iters 32 [--threads 2]

One warm-up forward, then the median of three. The last line printed is JSON.
Random weights and a random pair: speed does not depend on them.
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
    args = p.parse_args(argv)

    import torch

    from aquastereo.stereo.models import build_model, count_parameters

    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = build_model(args.variant, pretrained=False).to(args.device).eval()
    iters = args.iters or model.config.test_iters
    left = torch.rand(args.batch, 3, args.height, args.width, device=args.device)
    right = torch.rand(args.batch, 3, args.height, args.width, device=args.device)

    def forward() -> float:
        if args.device.startswith("cuda"):
            torch.cuda.synchronize()
        t = time.perf_counter()
        with torch.no_grad():
            model(left, right, iters=iters)
        if args.device.startswith("cuda"):
            torch.cuda.synchronize()
        return time.perf_counter() - t

    warm = forward()
    times = [forward() for _ in range(3)]
    result = {
        "variant": args.variant, "height": args.height, "width": args.width, "batch": args.batch, "iters": iters,
        "device": args.device, "threads": torch.get_num_threads(), "warmup_s": round(warm, 4),
        "forward_s": round(statistics.median(times), 4), "forward_s_all": [round(t, 4) for t in times],
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "parameters": count_parameters(model), "trainable_parameters": count_parameters(model, True),
        "torch": torch.__version__, "machine": platform.machine(),
    }
    if args.device.startswith("cuda"):
        result["peak_cuda_mb"] = round(torch.cuda.max_memory_allocated() / 2**20, 1)
        result["gpu"] = torch.cuda.get_device_name()
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
