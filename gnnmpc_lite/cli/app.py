"""Command line: ``gnnmpc-lite track | bench | collect | train | evaluate | report | plant | docs``.

This module holds the control commands (``track``, ``bench``, ``docs``), the parser and ``main``; the data and
model commands are in :mod:`gnnmpc_lite.cli.workflow`, the shared arguments in :mod:`gnnmpc_lite.cli.args`.

Inputs default to the files shipped in ``data/`` of the source checkout the package was installed from
(``pip install -e .``); outputs never do: ``collect`` and ``train`` write into the working directory unless
``--out`` says otherwise, so the shipped model is replaced only when its path is given. An existing output file
that is not of the command's own kind (a model for ``train``, a tracking summary for ``track --json``, ...) is
refused unless ``--force``. Every input is opened before long work starts; bad input exits with code 2 and a
message, never a traceback.
"""

from __future__ import annotations

import argparse
import runpy
import sys
from pathlib import Path

from . import notebooks as notebook_docs
from .args import FORCE_PLANT_HELP, NODES_HELP, plant_from_args
from .plant import cmd_plant
from .track import STEP_CHOICES, cmd_track, track_main
from .report import cmd_report
from .workflow import OUT_MODEL, OUT_TRAIN, TRAIN_SEED, cmd_collect, cmd_evaluate, cmd_train
from ..data import DATA_DIR as DATA
from ..data import DEFAULT_EVAL, DEFAULT_MODEL  # noqa: F401 (tests read the defaults here)
from .outputs import PLOT_FORMATS, check_output_path
from ..control.member import RADIUS_FRACTION
from ..control.tracking import TUNING_HALF_RANGE
from ..hardware.robot import MocapError
from ..train.loop import TrainConfig

__all__ = ["PLOT_FORMATS", "benchmark_names", "build_parser", "check_output_path", "main",
           "plant_from_args", "track_main"]

ROOT = DATA.parent
#: Short names of benchmarks (``gnnmpc-lite bench hardware`` is Table II, ``benchmarks/hardware_table.py``).
BENCH_ALIASES = {"hardware": "hardware_table"}


def benchmark_names() -> dict:
    """``{name: first line of its docstring}`` of every benchmark module (``benchmarks/NAME.py``, not ``_*``)."""
    import ast
    import importlib.util

    spec = importlib.util.find_spec("benchmarks")
    if spec is None or not spec.submodule_search_locations:
        return {}
    out = {}
    for folder in spec.submodule_search_locations:
        for f in sorted(Path(folder).glob("*.py")):
            if f.stem.startswith("_") or f.stem == "render_notebooks":
                continue
            try:
                doc = ast.get_docstring(ast.parse(f.read_text())) or ""
            except (OSError, SyntaxError, ValueError):
                doc = ""
            out[f.stem] = _plain(doc.strip().splitlines()[0]) if doc.strip() else ""
    return out


def _plain(text: str) -> str:
    """A docstring line as plain text for the terminal: ``code`` and :role:`target` without their RST markup."""
    import re

    text = re.sub(r":[a-z]+:`~?([^`]+)`", r"\1", text)
    return text.replace("``", "")


def cmd_bench(args) -> int:
    names = benchmark_names()
    if not names:
        raise FileNotFoundError("the benchmarks/ folder is not importable (install the checkout with "
                                "`pip install -e .`)")
    if args.which is None:
        print("benchmarks (run one with `gnnmpc-lite bench NAME [--help | --quick | ...]`):")
        aliases = {}
        for alias, target in BENCH_ALIASES.items():
            aliases.setdefault(target, []).append(alias)
        shown = {name: name + "".join(f" | {a}" for a in aliases.get(name, ())) for name in names}
        width = max(map(len, shown.values())) + 2
        for name, doc in names.items():
            print(f"  {shown[name]:<{width}}{doc}")
        if aliases:
            print("  (NAME | ALIAS: either name runs it)")
        return 0
    which = BENCH_ALIASES.get(args.which, args.which)
    if which not in names:
        raise ValueError(f"unknown benchmark {args.which!r}; expected one of {', '.join(names)}")
    return _run_module(f"benchmarks.{which}", args.rest)


def _run_module(name: str, argv) -> int:
    sys.argv = [name, *argv]
    try:
        runpy.run_module(name, run_name="__main__", alter_sys=True)
    except SystemExit as exc:  # the script's own exit (argparse's --help, a usage error, its return code)
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else _print_exit(exc.code))
    return 0


def _print_exit(message) -> int:  # a script's SystemExit("message"): an input it refused, exit code 2
    print(message, file=sys.stderr)
    return 2


def cmd_docs(args) -> int:
    if args.results:
        from . import results

        return results.run(check=args.check)
    return notebook_docs.run(args)


class HelpFormatter(argparse.HelpFormatter):
    """Every option's help ends with its default: ``(default: ...)`` appended unless the help already says
    ``default``; paths inside the checkout are shown relative to it, flags as ``off``."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text or action.default is argparse.SUPPRESS or action.nargs == argparse.REMAINDER:
            return text
        d = action.default
        if d is None:
            return text
        if isinstance(d, bool):
            d = "on" if d else "off"
        elif isinstance(d, Path):
            d = _show_path(d)
        return f"{text} (default: {str(d).replace('%', '%%')})"


def _show_path(path: Path) -> str:
    try:
        return f"{Path(path).resolve().relative_to(ROOT)} in the checkout"
    except ValueError:
        return f"{path} in the working directory" if not Path(path).is_absolute() else str(path)


PLANT_HELP = ("plant description JSON (e.g. data/plants/asl_trunk.json), or `hil` for the hardware-like trunk "
              "(gnnmpc_lite.hardware.profile) (default: the built-in trunk, TrunkSim)")
FORCE_HELP = "replace existing output files that are not of this command's kind (default: refuse them)"

DESCRIPTIONS = {
    "track": "Closed-loop MPC on the simulated trunk (or --plant): the end effector follows a circle or a figure-eight "
             "with a model of any kind (GNN, MLP, Koopman, SSM) and its MPC. The run starts with a settle phase "
             "(--settle) in which the reference holds the path's start; the errors cover the tracking phase "
             "(--seconds) only. Prints the summary as JSON (stdout) and the step times with this machine's dgemm "
             "rate (stderr).",
    "bench": "Run one benchmark script of benchmarks/ (without a name: list them). Arguments after the name go to the "
             "script: `gnnmpc-lite bench scaling --help`.",
    "collect": "Simulate the trunk (or --plant) under random excitation and store the trajectories as a dataset file "
               "(one seed per trajectory). An interrupted run resumes where it stopped. The shipped model was "
               "trained on the defaults.",
    "train": "Train the GNN dynamics model on a dataset from `gnnmpc-lite collect` (one line per epoch, early "
             "stopping), write the model and its training history, then print and store its stability report.",
    "evaluate": "Open-loop end-effector RMSE over 1 s windows of a held-out dataset (the paper's Table I): every "
                "shipped model beside the paper's figures, or one --model.",
    "report": "Stability report of a trained GNN model (gnnmpc_lite.train.stability): the spectral radius of its "
              "linearization at rest (zero input) and along the --data states, and its open-loop end-effector RMSE "
              "over 0.5 s and 1 s windows of --data. Without --data: the report stored in the model file (by `train` "
              "or an earlier `report --data`), with the data and time it was computed on. With --data: computed, "
              "printed, and stored in the model file (atomically) unless --no-store or the file is a shipped one in "
              "data/ (nothing is written there without --force). --stamp-plant P records the plant a model of any "
              "kind was trained on (its fingerprint, gnnmpc_lite.fingerprint), which track, evaluate and report "
              "check.",
    "plant": "What a plant is (its nodes, inputs, input bounds, period and fingerprint, which `train` records in a "
             "model and `track`, `evaluate` and `report` check) and how far its end effector reaches with its input "
             "bounds: every segment's input pair held at the limit in --directions directions until the trunk is "
             "still (gnnmpc_lite.sim.workspace.measure_reach). Choose the bounds so the reach covers the references "
             "you will track (docs/guide/bring_a_plant.md); --limit measures other bounds without editing the file.",
    "docs": "Execute the notebooks (full runs unless --fast) and write them with their figures into docs/notebooks/ "
            "as markdown + PNGs, with a table of each one's run time (docs/notebooks/README.md). --results instead "
            "fills every marked block of README.md and docs/ from its stored result file (docs/results/README.md).",
}


_TC = TrainConfig()  # the schedule --lr's help states
_H = TUNING_HALF_RANGE  # the input range --input-weight's help states the weight for


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gnnmpc-lite", description="Graph Neural MPC with local condensing: "
                                     "closed-loop tracking, data collection, training, evaluation and benchmarks.",
                                     formatter_class=HelpFormatter)
    from .. import __version__

    parser.add_argument("--version", action="version", version=f"gnnmpc-lite {__version__}",
                        help="print the version and exit")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def add(name, help_text):
        return sub.add_parser(name, help=help_text, description=DESCRIPTIONS[name], formatter_class=HelpFormatter)

    p = add("track", "closed-loop MPC tracking on the simulated trunk (the main job), any model kind")
    p.add_argument("--shape", choices=("circle", "figure8", "step"), default="circle",
                   help="reference path of the end effector; step: hold the start for 1 s (half of --seconds if "
                        "shorter), then move --radius-mm along x and hold")
    p.add_argument("--radius-mm", type=float, default=None,
                   help="circle radius, half-width of the eight, or length of the step (mm) (default: 40 on the "
                        "built-in trunk, --radius-frac of the reach on a member of the local trunk family)")
    p.add_argument("--radius-frac", type=float, default=None, metavar="F",
                   help="on a member of the local trunk family: the reference's size as a fraction of the member's "
                        "reach (gnnmpc_lite.sim.workspace.member_reach); --radius-mm overrides it (default: "
                        f"{RADIUS_FRACTION:g}, the scalability benchmark's)")
    p.add_argument("--period", type=float, default=10.0, help="seconds per lap (not used by the step)")
    p.add_argument("--seconds", type=float, default=20.0,
                   help="tracking duration (s), after the settle phase (not counted here)")
    p.add_argument("--settle", type=float, default=2.0,
                   help="settle phase before tracking (s): the reference holds the path's start, errors not counted")
    p.add_argument("--model", type=Path, default=None,
                   help="model file (.npz) of any kind: GNN, MLP, Koopman or SSM; a local-family GNN is moved onto "
                        "a member of any size (default: data/trunk_gnn.npz, or data/local_trunk_gnn.npz on a member "
                        "of the local trunk family)")
    p.add_argument("--plot", type=Path, default=None,
                   help="write the tracking plot here (.png, .pdf, .svg, ...) (default: no plot)")
    p.add_argument("--csv", type=Path, default=None, help="write one row per sample here (default: no CSV)")
    p.add_argument("--json", type=Path, default=None,
                   help="write the summary here (default: printed only)")
    p.add_argument("--plant", type=Path, default=None, help=PLANT_HELP)
    p.add_argument("--nodes", type=int, default=None, metavar="M", help=NODES_HELP)
    p.add_argument("--step", choices=STEP_CHOICES, default="auto",
                   help="the controller's step: 'exact' (Algorithm 1 as written, every stage linearized), 'fast' "
                        "(split RTI phases, frozen sensitivities, rollout reuse, DAQP, float32 predictions; "
                        "docs/guide/choose_the_levers.md) or 'auto': fast for a GNN on >= 30 nodes, exact otherwise "
                        "(gnnmpc_lite.control.options.options_for)")
    p.add_argument("--offset-free", action=argparse.BooleanOptionalAction, default=None,
                   help="offset-free tracking: a constant disturbance estimated from the prediction errors "
                        "(gnnmpc_lite.control.offset_free, gain TRUNK_OFFSET_FREE) (default: on for a GNN or MLP "
                        "model, off for Koopman and SSM, on a member of a family (local trunk, sheet) and with a "
                        "step that reuses its prediction (--step fast); gnnmpc_lite.registry.default_offset_free)")
    p.add_argument("--force-plant", action="store_true", help=FORCE_PLANT_HELP)
    p.add_argument("--input-weight", type=float, default=None, metavar="R",
                   help="input-level weight r of the OCP instead of TRUNK_TUNING's. For a GNN or MLP model an "
                        f"input u of half range h = (u_max - u_min)/2 costs r ({_H:g} u / h)^2: r per mm^2 on "
                        f"TrunkSim's +-{_H:g} mm inputs, and the same per fraction of the range on any plant, in mm "
                        "or in N "
                        "(gnnmpc_lite.control.tracking.trunk_ocp); a Koopman or SSM model's OCP takes r per input "
                        "unit squared as it is. The trunk's height barely responds to the inputs at a fixed "
                        "horizontal position, so offset-free tracking removes its vertical offset only with a small "
                        "r; PLAIN_TUNING's 1e-3 is the model comparisons' (docs/hardware_table.md; default: "
                        "TRUNK_TUNING's)")
    p.add_argument("--force", action="store_true", help=FORCE_HELP)
    p.set_defaults(func=cmd_track)

    p = add("bench", "run a benchmark script from benchmarks/ (without a name: list them)")
    p.add_argument("which", nargs="?", default=None, metavar="NAME",
                   help="which benchmark, benchmarks/NAME.py, or `hardware` for hardware_table (default: list the "
                        "benchmarks)")
    p.add_argument("rest", nargs=argparse.REMAINDER, help="arguments passed to the script (e.g. --quick, --help)")
    p.set_defaults(func=cmd_bench)

    p = add("collect", "collect trunk trajectories into a resumable dataset file")
    p.add_argument("--out", type=Path, default=OUT_TRAIN, help="dataset file to write; an interrupted run resumes")
    p.add_argument("--n-traj", type=int, default=50, help="number of trajectories")
    p.add_argument("--seconds", type=float, default=20.0, help="length of each trajectory (s)")
    p.add_argument("--kind", choices=("mixed", "random_walk", "quasi_periodic"), default="mixed",
                   help="input excitation (mixed: drawn per trajectory)")
    p.add_argument("--seed", type=int, default=TRAIN_SEED, help="seed of the first trajectory (one per trajectory)")
    p.add_argument("--plant", type=Path, default=None, help=PLANT_HELP)
    p.add_argument("--nodes", type=int, default=None, metavar="M", help=NODES_HELP)
    p.add_argument("--free-decay", action="store_true",
                   help="free decay instead of excitation: each trajectory starts at the rest pose with every joint "
                        "turned by a random rotation (--perturbation) and runs with zero input; --kind is ignored "
                        "(default: off)")
    p.add_argument("--perturbation", type=float, default=0.1,
                   help="with --free-decay: rad of joint angle, N(0, p^2 / n_joint) per rotation-vector component "
                        "(the plant's reset_perturbation)")
    p.set_defaults(func=cmd_collect)

    p = add("train", "train the GNN on a dataset (one line per epoch), then print and store its stability report")
    p.add_argument("--data", type=Path, default=OUT_TRAIN, help="training dataset (from `gnnmpc-lite collect`)")
    p.add_argument("--out", type=Path, default=OUT_MODEL,
                   help="model file to write, and its .history.csv beside it")
    p.add_argument("--epochs", type=int, default=100, help="maximum epochs (early stopping after 15 without gain)")
    p.add_argument("--batch-size", type=int, default=256, help="one-step samples per minibatch")
    p.add_argument("--lr", type=float, default=1e-3,
                   help=f"initial Adam step size; multiplied by {_TC.lr_factor:g} after every {_TC.patience} epochs "
                        "without a new best validation loss (counted from the start, the best or the last reduction), "
                        f"down to {_TC.min_lr:g} (gnnmpc_lite.train.loop.TrainConfig)")
    p.add_argument("--seed", type=int, default=0, help="seed of the initial weights and the minibatches")
    p.add_argument("--rollout-steps", type=int, default=1,
                   help="H > 1 adds the H-step rollout loss (backpropagation through the rollout); 1 = one-step only")
    p.add_argument("--rollout-weight", type=float, default=1.0, help="weight of the rollout loss")
    p.add_argument("--stability-weight", type=float, default=0.0,
                   help="weight mu of the rest-stability penalty: sum of (|eig| - bound)^2 over the eigenvalues of "
                        "the linearization at rest outside --stability-bound (gnnmpc_lite.train.penalty); 0 = off")
    p.add_argument("--stability-bound", type=float, default=1.0,
                   help="radius b of the stability penalty: eigenvalues at rest with modulus above b pay")
    p.add_argument("--memory", type=float, default=None, metavar="RATE",
                   help="train a memory model (gnnmpc_lite.gnn.memory): every node's state carries a filter of the "
                        "applied inputs, z+ = (1 - RATE) z + RATE u, and the network sees [u, u - z]; RATE in (0, 1], "
                        "1 keeps the last input (default: no memory)")
    p.add_argument("--init", type=Path, default=None,
                   help="continue from this GNN model file (its weights and normalisation) instead of a fresh model "
                        "(default: fresh weights from --seed)")
    p.add_argument("--time-budget", type=float, default=None,
                   help="seconds of training: stop before an epoch that would end past it, keeping the best "
                        "validation epoch. How many epochs fit depends on this machine's speed and load, so the "
                        "model written does too; --epochs alone gives the same model on every machine (default: no "
                        "limit)")
    p.add_argument("--eval", type=Path, default=None,
                   help="held-out dataset for the report's open-loop RMSE (default: the validation trajectories, "
                        "the last tenth of --data)")
    p.add_argument("--plant", type=Path, default=None, help=PLANT_HELP)
    p.add_argument("--force", action="store_true", help=FORCE_HELP)
    p.set_defaults(func=cmd_train)

    p = add("evaluate", "open-loop end-effector RMSE on the held-out windows (Table I)")
    p.add_argument("--model", type=Path, default=None,
                   help="one model file of any kind; with --plant of a local-family member a family GNN is moved onto "
                        "it (default: every shipped model in data/, with the paper's figures; on a local-family "
                        "member data/local_trunk_gnn.npz)")
    p.add_argument("--data", type=Path, default=DEFAULT_EVAL, help="held-out dataset (windows of 1 s)")
    p.add_argument("--plant", type=Path, default=None, help=PLANT_HELP)
    p.add_argument("--nodes", type=int, default=None, metavar="M", help=NODES_HELP)
    p.add_argument("--force-plant", action="store_true", help=FORCE_PLANT_HELP)
    p.set_defaults(func=cmd_evaluate)

    p = add("report", "stability report and open-loop errors of a trained GNN model, stored in the model file")
    p.add_argument("model", type=Path, metavar="MODEL", help="GNN model file (.npz) (default: none, required)")
    p.add_argument("--data", type=Path, default=None,
                   help="held-out dataset for the radii along the data and the open-loop RMSE, e.g. "
                        "data/trunk_eval.npz for the built-in trunk (default: print the report stored in MODEL)")
    p.add_argument("--plant", type=Path, default=None,
                   help="plant description JSON whose rest_state() is linearized; a local-family GNN is moved onto a "
                        "member of another size, whose report is then printed, not stored (default: the rest pose "
                        "from the data's initial states, velocity 0)")
    p.add_argument("--nodes", type=int, default=None, metavar="M", help=NODES_HELP)
    p.add_argument("--max-states", type=int, default=200, help="validation states linearized for the radii")
    p.add_argument("--no-store", action="store_true",
                   help="print only; do not store the report in MODEL (default: stored, atomically)")
    p.add_argument("--plot", type=Path, default=None,
                   help="write the report's figure here (.png, .pdf, .svg, ...): the open-loop end-effector error "
                        "against the horizon over the --data windows, and the eigenvalues at rest against the unit "
                        "circle (default: no plot)")
    p.add_argument("--stamp-plant", type=Path, default=None, metavar="P",
                   help="record in MODEL (any kind) that it was trained on plant P: a plant description JSON, `hil`, "
                        "or `builtin` for the built-in trunk; only this metadata entry changes, the predictions stay "
                        "bit-identical (default: no stamp)")
    p.add_argument("--force-plant", action="store_true", help=FORCE_PLANT_HELP)
    p.add_argument("--force", action="store_true",
                   help="store the report (or --stamp-plant) in a shipped model file in the checkout's data/, and "
                        "replace a --plot file that matplotlib did not write (default: printed only, nothing written "
                        "into data/)")
    p.set_defaults(func=cmd_report)

    p = add("plant", "a plant's nodes, inputs, bounds and fingerprint, and its tip reach for its input bounds")
    p.add_argument("--plant", type=Path, default=None, help=PLANT_HELP)
    p.add_argument("--nodes", type=int, default=None, metavar="M", help=NODES_HELP)
    p.add_argument("--directions", type=int, default=8, help="input directions on the limit circle for the reach")
    p.add_argument("--limit", type=float, default=None, metavar="U",
                   help="measure the reach with the bounds [-U, U] instead of the plant's own (default: the "
                        "plant's bounds)")
    p.add_argument("--no-reach", action="store_true", help="print the description only, without measuring the reach")
    p.set_defaults(func=cmd_plant)

    p = add("docs", "render the notebooks with their figures into docs/notebooks/")
    notebook_docs.add_arguments(p)
    p.add_argument("--results", action="store_true",
                   help="instead of the notebooks: fill the marked blocks of README.md and docs/ from their stored "
                        "result files (gnnmpc_lite.cli.results); with --check, list the blocks that differ and exit "
                        "with code 1 if one does")
    p.set_defaults(func=cmd_docs)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, TypeError, OSError, MocapError) as exc:  # bad input, an unwritable/unreadable file or a
        # mocap that lost the trunk (the hil plant's torque is already off): exit code 2
        print(f"gnnmpc-lite {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
