"""AquaStereo: physically controlled underwater stereo data, and the tools to measure stereo matchers on it.

Every verb exits 0 on success and 2 on bad input, printing one line on
stderr (``aquastereo: error: ...``) and never a traceback. This module parses
arguments and prints messages; the work is done in the package.
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings

from .diffusion.settings import CROSS_VIEWS, MODES, NOISE_WARPS, NOISES
from .errors import InputError, RunError
from .render.choices import SHADINGS, VEILS
from .versions import aquastereo_version


class _Parser(argparse.ArgumentParser):
    """argparse whose usage errors are one line and exit 2."""

    def error(self, message: str) -> None:  # noqa: D401 - argparse API
        self.exit(2, f"{self.prog}: error: {message}\n")


class _Switch(argparse.Action):
    """A boolean flag in the one form every verb uses: ``--x`` turns it on, ``--no-x`` off.

    ``legacy_values``: the older ``--x on|off`` spelling, still read for one release with a one-line
    notice on stderr saying the new form.
    """

    def __init__(self, option_strings, dest, default=None, help=None, legacy_values: bool = False, **kw):
        names = []
        for o in option_strings:
            names.append(o)
            if o.startswith("--") and not o.startswith("--no-"):
                names.append("--no-" + o[2:])
        self.legacy = legacy_values
        super().__init__(names, dest, nargs="?" if legacy_values else 0, default=default, help=help,
                         metavar="" if legacy_values else None)

    def __call__(self, parser, namespace, values, option_string=None):
        if option_string.startswith("--no-"):
            if values not in (None, []):
                parser.error(f"{option_string} takes no value")
            setattr(namespace, self.dest, False)
            return
        if values in (None, []):
            setattr(namespace, self.dest, True)
            return
        if values not in ("on", "off"):
            parser.error(f"{option_string}: write {option_string} or --no-{option_string[2:]}, not {values!r}")
        new = option_string if values == "on" else f"--no-{option_string[2:]}"
        print(f"note: '{option_string} {values}' is the older spelling of {new}", file=sys.stderr)
        setattr(namespace, self.dest, values == "on")

    def format_usage(self) -> str:
        return " | ".join(self.option_strings)


def _progress(p) -> None:
    p.add_argument("--progress", action=_Switch, default=True,
                   help="progress bars and notes on stderr (default); --no-progress: none (errors are still "
                        "printed, one line, exit 2)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="aquastereo", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"aquastereo {aquastereo_version()}")
    sub = parser.add_subparsers(dest="verb", metavar="VERB", parser_class=_Parser)
    sub.required = True
    _add_info(sub)
    _add_prompts(sub)
    _add_generate(sub)
    _add_check(sub)
    # --- evaluate verb (owned by the evaluation work) ---
    _add_evaluate(sub)
    # --- end evaluate verb ---
    _add_predict(sub)
    _add_train(sub)
    _add_distill(sub)
    _add_experiment(sub)
    _add_import_weights(sub)
    for action in sub._choices_actions:  # each verb's help: its one-line description, an example, exit codes
        verb = sub.choices[action.dest]
        verb.description = verb.description or action.help
        example = f"example:\n  {EXAMPLES[action.dest]}\n\n" if action.dest in EXAMPLES else ""
        verb.epilog = example + EXIT_CODES.get(action.dest, EXIT_CODES[None])
        verb.formatter_class = argparse.RawDescriptionHelpFormatter
    return parser


def reference_markdown(width: int = 100) -> str:
    """docs/cli.md: every verb's ``--help`` (and each ``experiment`` sub-verb's), at a fixed width.

    ``python -c "from aquastereo.cli import reference_markdown as r; print(r(), end='')" > docs/cli.md``
    writes it; a test keeps the file equal to what the parser says.
    """
    saved = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = str(width)
    try:
        parser = build_parser()
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        out = ["# The aquastereo command", "", "Every verb's `--help`, as the installed command prints it "
               "(this file is generated from the parser; `tests/test_reliability.py` keeps it current).", "",
               "```", parser.format_help().rstrip(), "```"]
        for name, verb in sub.choices.items():
            out += ["", f"## aquastereo {name}", "", "```", verb.format_help().rstrip(), "```"]
            nested = [a for a in verb._actions if isinstance(a, argparse._SubParsersAction)]
            for inner in nested:
                for sub_name, sub_verb in inner.choices.items():
                    out += ["", f"### aquastereo {name} {sub_name}", "", "```", sub_verb.format_help().rstrip(), "```"]
        return "\n".join(out) + "\n"
    finally:
        if saved is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = saved


#: One example per verb, shown under its --help.
EXAMPLES = {
    "info": "aquastereo info --model igev",
    "prompts": "aquastereo prompts show coastal-green-shallow-sunlit",
    "generate": "aquastereo generate --out ds --num 8 --water 3C --sweep turbidity=0,0.5,1,2",
    "check": "aquastereo check ds --stats",
    "evaluate": "aquastereo evaluate --method sgbm --dataset uwstereo:/data/uwstereo --protocol paper",
    "predict": "aquastereo predict --checkpoint runs/small/last.safetensors left.png right.png --out pred",
    "train": "aquastereo train configs/train-small.yaml --resume",
    "distill": "aquastereo distill configs/distill-small.yaml",
    "experiment": "aquastereo experiment run cpu-training-sets --scale smoke --out runs/cpu",
    "import-weights": "aquastereo import-weights igev++ sceneflow.pth igev-sceneflow.safetensors",
}
_EXIT = "exit codes: 0 done; 2 bad input (one line on stderr, nothing half-written); 1 the run failed; 130 interrupted"
EXIT_CODES = {
    None: _EXIT,
    "check": "exit codes: 0 the dataset is intact; 1 a problem was found (each says what a repair would do); "
             "2 bad input",
    "generate": _EXIT + " (what finished is kept: rerun the same command to resume)",
}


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
    except RunError as exc:
        print(f"aquastereo {args.verb}: failed: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"aquastereo {args.verb}: interrupted (what finished is kept; rerun the same command to resume)",
              file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader of stdout went away (| head): stop quietly, as other tools do
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141


# --- info ---------------------------------------------------------------------------------


def _add_info(sub) -> None:
    p = sub.add_parser("info", help="versions, Mitsuba variant, LLVM, weights found")
    p.add_argument("--checkpoint", default=None, help="describe a matcher checkpoint (architecture, parameters, training)")
    # the presets are written out: importing the model code here would cost every command 3 s of start-up
    p.add_argument("--model", default=None, help="parameter count of a freshly built variant or preset "
                                                  "(igev, small, resnet+dinov2, vgg19+dinov2, aquastereo, "
                                                  "aquastereo-vitb, aquastereo-reference, aquastereo-reference-vitb, "
                                                  "psmnet, stereobase)")
    p.set_defaults(func=_run_info)


def _run_info(args) -> int:
    if args.checkpoint or args.model:
        from .stereo.models.describe import describe_checkpoint, describe_model

        info = describe_checkpoint(args.checkpoint) if args.checkpoint else describe_model(args.model)
        for key, value in info.items():
            print(f"{key:>22}: {value}")
        return 0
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
    _progress(p)
    p.add_argument("--source", default="middlebury-motorcycle",
                   help="middlebury-motorcycle (default) | procedural[:HxW] | folder:PATH")
    p.add_argument("--pseudo-gt", default=None, metavar="METHOD",
                   help="label folder pairs that have no disparity with a matcher (a checkpoint file, or sgbm); "
                        "labels that fail a left-right check are masked")
    p.add_argument("--num", type=int, default=None, help="number of samples (default: 4; sweeps: per value)")
    p.add_argument("--seed", type=int, default=0, help="base seed; every choice derives from (seed, index)")
    p.add_argument("--scale", type=float, default=None, help="resize source pairs by this factor")
    water = p.add_mutually_exclusive_group()
    water.add_argument("--water", help="Jerlov water type: I IA IB II III 1C 3C 5C 7C 9C")
    water.add_argument("--prompt", help="prompt id, or 'random' to sample one per sample")
    p.add_argument("--depth-m", type=float, default=None, help="camera depth below the surface, metres")
    p.add_argument("--turbidity", type=float, default=None, help="multiplier on scattering (1 = as measured)")
    p.add_argument("--lights", choices=["sun", "sun+spot", "spot"], default=None,
                   help="the light: sun through the sea surface (default), sun plus the rig's spot lights, or the "
                        "spot lights alone (night, deep water)")
    p.add_argument("--g", type=float, default=None, help="Henyey-Greenstein asymmetry of the water (default 0.9)")
    p.add_argument("--iop-source", default=None, help="Jerlov IOP source: solonenko2015 (default, all ten types) "
                                                      "or williamson2022 (IB-5C)")
    p.add_argument("--iops", default=None, metavar="FILE.json",
                   help="your own IOPs: JSON with wavelength_nm, a, b (1/m) and optional kd (a cross-check: the light at "
                        "depth comes from a and b), 400-700 nm")
    p.add_argument("--sweep", action="append", default=[], metavar="PARAM=V1,V2,...",
                   help="vary one parameter over values, geometry and the rest fixed")
    scene = p.add_argument_group("where the scene sits (the baseline is scaled; images and disparity are kept)")
    scene.add_argument("--range-m", default=None, metavar="LOW:HIGH",
                       help="each scene's median range drawn in LOW:HIGH metres (log-uniform; one value fixes it), "
                            "or 'native' (the source's own calibration)")
    scene.add_argument("--visibility", default=None, metavar="LOW:HIGH",
                       help="each scene's median range at LOW:HIGH attenuation lengths of its water's clearest band "
                            "(c * r; default for procedural sources 0.2:2; others keep their calibration)")
    scene.add_argument("--hold", choices=["range", "visibility"], default=None,
                       help="what a sweep over water holds fixed: the range (default) or the visibility")
    p.add_argument("--observable-margin", type=float, default=None, metavar="X",
                   help="a pixel is observable where its direct signal adds at least X times the camera's floor "
                        "(max of one 8-bit code and the noise) in a band, in both views (default 2)")
    p.add_argument("--shading", choices=list(SHADINGS), default=SHADINGS[0],
                   help="how the sun's light at depth falls on each surface: by its orientation (normals from the "
                        "disparity, the in-water light field from the light model; default) or flat (every "
                        "surface as a horizontal plate facing up, as before)")
    p.add_argument("--scene-margin", type=float, default=None, metavar="X",
                   help="the scene goes on past the picture, so the water's forward scatter near the edges "
                        "sees it: analytic, each border carried outwards by X of that side and the world past it "
                        "like its outer ring; mitsuba, any X > 0 carries the border out to the horizon (default "
                        "0.25; 0: the scene ends with the picture)")
    p.add_argument("--renderer", choices=["mitsuba", "analytic"], default="mitsuba",
                   help="mitsuba (default): path traced through a participating medium; analytic: the revised "
                        "underwater image formation model with the same light model, fast")
    p.add_argument("--spp", type=int, default=None, help="samples per pixel (mitsuba)")
    p.add_argument("--workers", type=int, default=1,
                   help="samples rendered at once: local worker processes, or the CPUs of a local Ray cluster")
    p.add_argument("--executor", choices=["local", "ray"], default="local",
                   help="local (this machine) or ray (Ray tasks; pip install -e '.[ray]')")
    p.add_argument("--ray-address", default=None, metavar="ADDR",
                   help="with --executor ray: a running cluster (HOST:PORT from 'ray start --head'); "
                        "without it a local cluster of --workers CPUs is started")
    p.add_argument("--verify", action="store_true",
                   help="resuming: check every listed file's sha256, not only its presence and size; damaged "
                        "samples are moved to .damaged/ and rendered again")
    p.add_argument("--denoise", action=_Switch, default=True,
                   help="denoise the path-traced passes (default); --no-denoise: keep them as rendered")
    p.add_argument("--veil", choices=list(VEILS), default=VEILS[0],
                   help="mitsuba: the veil from the shared light model (default, noise-free) or path traced "
                        "through the sea surface at --depth-m (the slow witness)")
    p.add_argument("--exposure", default="auto", help="'auto' or a linear gain for the 8-bit images")
    p.add_argument("--device", default=None,
                   help="cpu (default) or cuda[:N]: where the analytic renderer's light and the diffusion refiner run "
                        "(Mitsuba picks its own variant)")
    d = p.add_argument_group("diffusion refiner (SD 1.5 + ControlNet-depth; pip install -e '.[diffusion]')")
    d.add_argument("--refine", choices=["diffusion"], default=None, help="refine the pairs with latent diffusion")
    d.add_argument("--sd", default=None, metavar="SD_PATH", help="Stable Diffusion 1.5: a diffusers folder or one file")
    d.add_argument("--sd-config", default=None, metavar="DIR", help="configs for a single-file --sd")
    d.add_argument("--controlnet", default=None, metavar="CN_PATH", help="control_v11f1p_sd15_depth folder or file")
    d.add_argument("--controlnet-config", default=None, metavar="DIR", help="config for a single-file --controlnet")
    d.add_argument("--mode", choices=list(MODES), default=None,
                   help="hybrid (default): refine the physical render; diffusion: the paper's text + depth pipeline")
    d.add_argument("--strength", type=float, default=None, help="hybrid img2img strength in (0, 1] (default 0.35)")
    d.add_argument("--steps", type=int, default=None, help="DDIM steps (default 50)")
    d.add_argument("--guidance", type=float, default=None, help="classifier-free guidance scale (default 7.5)")
    d.add_argument("--noise", choices=list(NOISES), default=None,
                   help="shared (default): the right view's noise is the left's warped by the disparity")
    d.add_argument("--noise-warp", choices=list(NOISE_WARPS), default=None,
                   help="how the shared noise follows the disparity: integral (default; stays white noise) or "
                        "bilinear (the older warp: neighbours correlate at fractional disparities)")
    d.add_argument("--lr-module", action=_Switch, legacy_values=True, default=None,
                   help="the LR-consistency module (default on); --no-lr-module for the ablation")
    d.add_argument("--cross-view", choices=[*CROSS_VIEWS, "on"], default=None,
                   help="cross-view attention: the right view also attends to the left's tokens, on its own rows "
                        "(epipolar, default; 'on' is the same) or everywhere (global); off for the ablation")
    d.add_argument("--epipolar-band", type=int, default=None, metavar="ROWS",
                   help="with --cross-view epipolar: rows each side of its own a right token sees of the left, at "
                        "every UNet level (default 0: its own row)")
    d.add_argument("--max-break-px", type=float, default=None, metavar="X",
                   help="refine again with a new seed while the pair's Break px is above X (the attempts are recorded)")
    d.add_argument("--max-attempts", type=int, default=None, help="with --max-break-px: tries per sample (default 3)")
    p.set_defaults(func=_run_generate)


def _run_generate(args) -> int:
    from .generate import GenerateConfig, run_generate

    if args.cross_view == "on":
        print("note: '--cross-view on' is the older spelling of --cross-view epipolar", file=sys.stderr)
        args.cross_view = "epipolar"
    config = GenerateConfig.from_args(args, argv=sys.argv)
    run_generate(config, progress=args.progress)
    return 0


# --- check --------------------------------------------------------------------------------


def _add_check(sub) -> None:
    p = sub.add_parser("check", help="integrity, checksums, LR consistency, statistics")
    p.add_argument("dir", help="dataset folder")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--stats", action="store_true",
                   help="colour and contrast statistics (Lab means, RMS contrast, UCIQE, UIQM) of the final, "
                        "physical and clean left views, to compare CG, hybrid and diffusion sets")
    p.add_argument("--repair", action="store_true",
                   help="rebuild manifest.jsonl from its intact lines and the intact sample folders "
                        "(the old file is kept as manifest.jsonl.bak-TIME; no sample is deleted)")
    p.set_defaults(func=_run_check)


def _run_check(args) -> int:
    from .check import check_dataset, repair_dataset

    if args.repair:
        for line in repair_dataset(args.dir):
            print(line)
    report = check_dataset(args.dir, stats=args.stats)
    if args.json:
        import json

        print(json.dumps(report.to_dict(), indent=2))
    else:
        print(report.to_text())
    return 0 if report.ok else 1


# --- evaluate -----------------------------------------------------------------------------


def _add_evaluate(sub) -> None:
    p = sub.add_parser("evaluate", help="EPE / D1 per split, JSON + Markdown + CSV")
    p.add_argument("--method", required=True, help="sgbm[:key=value,...] | predictions:DIR | CHECKPOINT file")
    p.add_argument("--dataset", required=True,
                   help="middlebury-motorcycle | NAME:ROOT with NAME one of sceneflow, kitti12, kitti15, "
                        "middlebury, eth3d, uwstereo, flsea, squid, tartanair, aquastereo")
    p.add_argument("--protocol", default=None,
                   help="paper (the authors' rule for the dataset: paper-uwstereo, paper-kitti, paper-sceneflow, "
                        "paper-middlebury, paper-eth3d), kitti, kitti-noc, middlebury, eth3d, sceneflow, all-pixels, "
                        "noc (default: the dataset's own)")
    p.add_argument("--out", default=None, help="result JSON path (default: evaluation/<method>-<dataset>.json); "
                                               ".md, .csv and .timing.json are written beside it")
    p.add_argument("--limit", type=int, default=None, help="evaluate only the first N pairs")
    p.add_argument("--config", default=None, help="YAML mapping dataset names to roots (or $AQUASTEREO_DATASETS)")
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                   help="dataset loader option, e.g. passes=both (sceneflow), env=ocean (tartanair)")
    _progress(p)
    p.set_defaults(func=_run_evaluate)


def _run_evaluate(args) -> int:
    from .stereo.evaluate import EvaluateConfig, describe_run, result_table, run_evaluate

    options = {}
    for item in args.option:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise InputError(f"--option {item!r} must be KEY=VALUE")
        options[key] = value
    config = EvaluateConfig(method=args.method, dataset=args.dataset, protocol=args.protocol, out=args.out,
                            limit=args.limit, config=args.config, dataset_options=options,
                            progress=args.progress)
    result, paths = run_evaluate(config)
    for warning in result.get("warnings", []):
        print(f"warning: {warning}", file=sys.stderr)
    print("\n".join(describe_run(result)))
    print(result_table(result), end="")
    print(f"protocol {result['protocol']['name']}; wrote {', '.join(str(p) for p in paths)}")
    return 0


# --- predict / train (the matcher) --------------------------------------------------------


def _add_predict(sub) -> None:
    p = sub.add_parser("predict", help="disparity (PFM), colour map (PNG), point cloud (PLY) from a checkpoint")
    p.add_argument("left", help="left image, or a folder of left images")
    p.add_argument("right", help="right image, or a folder of right images with the same names")
    p.add_argument("--checkpoint", required=True, help="matcher checkpoint (.safetensors with its .yaml beside)")
    p.add_argument("--out", required=True, help="output folder (one sub-folder per pair for folders)")
    p.add_argument("--calib", default=None, help="calib.txt (Middlebury) or calibration.json for the PLY; "
                                                 "without it a nominal calibration is used (scale arbitrary)")
    p.add_argument("--ply", action=_Switch, default=True, help="write cloud.ply (default); --no-ply: do not")
    p.add_argument("--max-depth", type=float, default=None, help="drop points farther than this (metres)")
    p.add_argument("--device", default="auto", help="auto, cpu or cuda[:N]")
    p.add_argument("--iters", type=int, default=None, help="GRU updates (default: the model's test_iters)")
    p.add_argument("--amp", choices=("bf16", "fp16"), default=None,
                   help="run the matcher in bfloat16 (CPUs with AMX/AVX512-BF16, CUDA) or float16 (CUDA); "
                        "default float32")
    p.add_argument("--compile", action="store_true",
                   help="compile the matcher's update block with torch.compile (faster after the first pair of "
                        "each size; on the CPU it needs g++)")
    p.add_argument("--batch-size", type=int, default=1, help="pairs of the same size run together")
    p.set_defaults(func=_run_predict)


def _run_predict(args) -> int:
    from .stereo.predict import PredictConfig, run_predict

    result = run_predict(PredictConfig(checkpoint=args.checkpoint, left=args.left, right=args.right, out=args.out,
                                       calib=args.calib, device=args.device, iters=args.iters, amp=args.amp,
                                       compile=args.compile, batch_size=args.batch_size, ply=args.ply,
                                       max_depth=args.max_depth))
    for note in result.notes:
        print(f"note: {note}")
    print(f"wrote {len(result.written)} files to {args.out}")
    return 0


def _add_train(sub) -> None:
    p = sub.add_parser("train", help="train the matcher from a YAML config (single process, or under torchrun)")
    p.add_argument("config", help="training config YAML (see aquastereo.stereo.train.TrainConfig)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.safetensors and last.state.pt")
    _progress(p)
    p.set_defaults(func=_run_train)


def _run_train(args) -> int:
    from .stereo.train import TrainConfig, train

    summary = train(TrainConfig.from_yaml(args.config), resume=args.resume, progress=args.progress)
    return _report_training(summary, "trained")


def _report_training(summary: dict, verb: str) -> int:
    if summary["rank"] != 0:
        return 0  # under torchrun only rank 0 reports
    metrics = ", ".join(f"{k} {v:.4g}" for k, v in summary["metrics"].items() if not k.startswith("perturb/"))
    print(f"{verb} {summary['steps']} steps in {summary['seconds']:.0f} s ({metrics}); wrote {summary['final']}")
    return 0


def _add_distill(sub) -> None:
    p = sub.add_parser("distill", help="cross-domain self-distillation: a frozen clean teacher, a perturbed "
                                       "underwater student (single process, or under torchrun)")
    p.add_argument("config", help="distillation config YAML (see aquastereo.distill.trainer.DistillConfig; "
                                  "example: configs/distill-small.yaml)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.safetensors and last.state.pt")
    _progress(p)
    p.set_defaults(func=_run_distill)


def _run_distill(args) -> int:
    from .distill.trainer import distill, load_config

    summary = distill(load_config(args.config), resume=args.resume, progress=args.progress)
    return _report_training(summary, "distilled")

def _add_experiment(sub) -> None:
    p = sub.add_parser("experiment", help="experiments as data: the paper's tables and the CG / diffusion / hybrid "
                                          "comparison, cached and resumable")
    verbs = p.add_subparsers(dest="experiment_verb", metavar="list|run|report")
    verbs.required = True
    q = verbs.add_parser("list", help="the shipped specs and those in ./experiments/ (and their scales)")
    q.set_defaults(func=_run_experiment_list)
    q = verbs.add_parser("run", help="run a spec: build datasets, train, evaluate, report")
    q.add_argument("spec", help="an experiment spec YAML (a path) or the name of a shipped one (e.g. table5-distillation)")
    q.add_argument("--scale", default=None, help="one of the spec's scales (default: its first)")
    q.add_argument("--out", default=None, help="run directory (default: runs/experiments/NAME-SCALE)")
    q.add_argument("--input", action="append", default=[], metavar="NAME=PATH",
                   help="a path the spec needs (dataset roots, weights); repeatable")
    q.add_argument("--inputs", default=None, metavar="FILE.yaml", help="the same as a YAML mapping NAME: PATH")
    q.add_argument("--resume", action="store_true", help="continue the run in --out (finished steps are reused)")
    q.add_argument("--strict", action="store_true", help="exit 2 when a row cannot run (default: report it as not run)")
    _progress(q)
    q.set_defaults(func=_run_experiment_run)
    q = verbs.add_parser("report", help="write RUN_DIR/report.{md,tex,csv} again and print the Markdown")
    q.add_argument("run_dir")
    q.set_defaults(func=_run_experiment_report)


def _spec_dirs():
    """Where specs are found by name: ./experiments (a user's own) first, then the ones the package ships."""
    from pathlib import Path

    from .experiments import SPECS

    return [d for d in (Path.cwd() / "experiments", SPECS) if d.is_dir()]


def _find_spec(name: str):
    from pathlib import Path

    p = Path(name)
    if p.is_file():
        return p
    for d in _spec_dirs():
        for cand in (d / name, d / f"{name}.yaml"):
            if cand.is_file():
                return cand
    raise InputError(f"experiment spec not found: {name} (see aquastereo experiment list)")


def _run_experiment_list(args) -> int:
    from .experiments.spec import load_spec

    seen = set()
    for d in _spec_dirs():
        for path in sorted(d.glob("*.yaml")):
            if path.name in seen:
                continue
            seen.add(path.name)
            spec = load_spec(path)
            print(f"{path.stem:28s} scales: {', '.join(spec.scales):20s} {spec.title}")
    if not seen:
        print("no experiment specs found (looked in ./experiments and the package's experiments/)")
    return 0


def _run_experiment_run(args) -> int:
    import json
    from pathlib import Path

    from .experiments.report import markdown, write_report
    from .experiments.runner import Runner, versions
    from .experiments.spec import load_spec, parse_inputs

    path = _find_spec(args.spec)
    spec = load_spec(path, args.scale)
    inputs = parse_inputs(args.input, args.inputs)
    out = Path(args.out or f"runs/experiments/{spec.name}-{spec.scale}")
    meta = out / "experiment.json"
    if meta.is_file():
        old = json.loads(meta.read_text())
        if (old.get("name"), old.get("scale")) != (spec.name, spec.scale):
            raise InputError(f"{out} holds experiment {old.get('name')} at scale {old.get('scale')}; choose another --out")
        if not args.resume:
            raise InputError(f"{out} holds an earlier run of this experiment: add --resume to continue it "
                             "(finished steps are reused), or choose another --out")
    elif out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InputError(f"{out} is not an empty folder and holds no experiment run; choose another --out")
    runner = Runner(spec, out, inputs, strict=args.strict, progress=args.progress)  # validates before writing
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot write to {out}: {exc.strerror or exc}") from None
    meta.write_text(json.dumps({"name": spec.name, "scale": spec.scale, "spec_path": str(path), "spec": spec.raw,
                                "inputs": inputs, "versions": versions()}, indent=1, sort_keys=True) + "\n")
    results = runner.run()
    write_report(spec, results, out)
    print(markdown(spec, results), end="")
    print(f"wrote {out}/report.md, report.tex, report.csv (and report.png with matplotlib)")
    return 0


def _run_experiment_report(args) -> int:
    from .experiments.report import load_run, markdown, write_report

    spec, results = load_run(args.run_dir)
    write_report(spec, results, args.run_dir)
    print(markdown(spec, results), end="")
    return 0


def _add_import_weights(sub) -> None:
    p = sub.add_parser("import-weights", help="convert released weights (official IGEV++, the AquaStereo "
                                              "authors') to an AquaStereo checkpoint")
    p.add_argument("kind", choices=["igev++", "aquastereo-reference", "aquastereo-reference-vitb"],
                   help="whose release: igev++ (gangweix/IGEV-plusplus .pth files), aquastereo-reference "
                        "(qz-wei/AquaStereo's AquaStereo_vits_best.pth) or aquastereo-reference-vitb (..._vitb_best.pth)")
    p.add_argument("src", help="the released file, e.g. sceneflow.pth or AquaStereo_vits_best.pth")
    p.add_argument("out", help="the checkpoint to write (.safetensors, with its .yaml beside it)")
    p.set_defaults(func=_run_import_weights)


def _run_import_weights(args) -> int:
    from pathlib import Path

    from .stereo.importers import import_official_igev

    out = Path(args.out)
    if out.suffix not in ("", ".safetensors"):
        raise InputError(f"the output must be a .safetensors file, got {out}")
    if args.kind != "igev++":
        from .stereo.importers import import_reference

        info = import_reference(args.kind, args.src, out)
        dropped = info["dropped_keys"]
        print(f"mapped {info['mapped_keys']} tensors of {info['source_keys']} keys; dropped "
              f"{info['aliases_dropped']} aliases (the context network's norm3, equal to downsample.1) and "
              f"{len(dropped)} tensors their forward never uses: {', '.join(dropped)}")
        print(f"wrote {info['checkpoint']} and {info['config']}; feed it 0..1 images")
        return 0
    info = import_official_igev(args.src, out)
    print(f"mapped {info['mapped_keys']} tensors ({info['official_keys']} official keys, aliases dropped); "
          f"wrote {info['checkpoint']} and {info['config']}; feed it 0..1 images")
    return 0


if __name__ == "__main__":
    sys.exit(main())
