"""The ``aquastereo`` command: argument parsing and messages only.

Every verb exits 0 on success and 2 on bad input, printing one line on
stderr (``aquastereo: error: ...``) and never a traceback.
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings

from .errors import InputError


class _Parser(argparse.ArgumentParser):
    """argparse whose usage errors are one line and exit 2."""

    def error(self, message: str) -> None:  # noqa: D401 - argparse API
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="aquastereo", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="verb", metavar="VERB", parser_class=_Parser)
    sub.required = True
    _add_info(sub)
    _add_prompts(sub)
    _add_generate(sub)
    _add_check(sub)
    # --- evaluate verb (owned by the evaluation work) ---
    # --- end evaluate verb ---
    return parser


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("USE_HUB_KERNELS", "0")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    warnings.filterwarnings("ignore", message='.*"Matplotlib" related API features.*')
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except InputError as exc:
        print(f"aquastereo {args.verb}: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"aquastereo {args.verb}: interrupted", file=sys.stderr)
        return 130


# --- info ---------------------------------------------------------------------------------


def _add_info(sub) -> None:
    p = sub.add_parser("info", help="versions, Mitsuba variant, LLVM, weights found")
    p.set_defaults(func=_run_info)


def _run_info(args) -> int:
    from .info import collect_info

    for key, value in collect_info().items():
        print(f"{key:>22}: {value}")
    return 0


# --- prompts ------------------------------------------------------------------------------


def _add_prompts(sub) -> None:
    p = sub.add_parser("prompts", help="the physics-inspired prompt pool")
    p.add_argument("action", nargs="?", default="list", choices=["list", "show"])
    p.add_argument("id", nargs="?", help="prompt id (with show)")
    p.set_defaults(func=_run_prompts)


def _run_prompts(args) -> int:
    from .media import get_prompt, load_pool

    if args.action == "list":
        for prompt in load_pool():
            print(f"{prompt.id:<40} {prompt.text}")
        return 0
    if not args.id:
        raise InputError("prompts show needs a prompt id (see 'aquastereo prompts list')")
    prompt = get_prompt(args.id)
    import json

    print(json.dumps(prompt.to_dict(), indent=2))
    return 0


# --- generate -----------------------------------------------------------------------------


def _add_generate(sub) -> None:
    p = sub.add_parser("generate", help="the main job: write an underwater stereo dataset")
    p.add_argument("--out", required=True, help="output dataset folder")
    p.add_argument("--source", default="middlebury-motorcycle",
                   help="middlebury-motorcycle (default) | procedural[:HxW] | folder:PATH")
    p.add_argument("--num", type=int, default=None, help="number of samples (default: 4; sweeps: per value)")
    p.add_argument("--seed", type=int, default=0, help="base seed; every choice derives from (seed, index)")
    p.add_argument("--scale", type=float, default=None, help="resize source pairs by this factor")
    water = p.add_mutually_exclusive_group()
    water.add_argument("--water", help="Jerlov water type: I IA IB II III 1C 3C 5C 7C 9C")
    water.add_argument("--prompt", help="prompt id, or 'random' to sample one per sample")
    p.add_argument("--depth-m", type=float, default=None, help="camera depth below the surface, metres")
    p.add_argument("--turbidity", type=float, default=None, help="multiplier on scattering (1 = as measured)")
    p.add_argument("--lights", choices=["sun", "sun+spot", "spot"], default=None)
    p.add_argument("--sweep", action="append", default=[], metavar="PARAM=V1,V2,...",
                   help="vary one parameter over values, geometry and the rest fixed")
    p.add_argument("--renderer", choices=["mitsuba", "analytic"], default="mitsuba")
    p.add_argument("--spp", type=int, default=None, help="samples per pixel (mitsuba)")
    p.add_argument("--workers", type=int, default=1, help="local worker processes")
    p.add_argument("--no-denoise", action="store_true", help="skip the range-guided denoise")
    p.add_argument("--exposure", default="auto", help="'auto' or a linear gain for the 8-bit images")
    p.set_defaults(func=_run_generate)


def _run_generate(args) -> int:
    from .generate import GenerateConfig, run_generate

    config = GenerateConfig.from_args(args, argv=sys.argv)
    run_generate(config)
    return 0


# --- check --------------------------------------------------------------------------------


def _add_check(sub) -> None:
    p = sub.add_parser("check", help="integrity, checksums, LR consistency, statistics")
    p.add_argument("dir", help="dataset folder")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=_run_check)


def _run_check(args) -> int:
    from .io.check import check_dataset

    report = check_dataset(args.dir)
    if args.json:
        import json

        print(json.dumps(report.to_dict(), indent=2))
    else:
        print(report.to_text())
    return 0 if report.ok else 1


if __name__ == "__main__":
    sys.exit(main())
