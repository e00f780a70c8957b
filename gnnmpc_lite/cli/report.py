"""``gnnmpc-lite report MODEL``: a GNN's stability report, stored in the model file or computed on a dataset.

The report (:func:`~gnnmpc_lite.train.stability.stability_report`: the rest linearization's spectral radius and the
rollout's growth on held-out data) is stored by ``train``; ``report`` prints it, recomputes it on ``--data`` (and
stores it unless the file is shipped or ``--no-store``), or records a plant fingerprint in a model file
(``--stamp-plant``). The parser that calls it is :mod:`gnnmpc_lite.cli`.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from .._checks import same_period
from ..data import DATA_DIR as DATA
from .args import (check_model_plant, data_plant_stamp, dated_report, inside, load_dataset_arg, matching_plant,
                   plant_for_structure, plant_stamp)
from .outputs import MODEL_FILE, check_output_path

__all__ = ["cmd_report"]


def cmd_report(args) -> int:
    path = Path(args.model)
    if args.max_states < 1:
        raise ValueError(f"`--max-states` must be >= 1, got {args.max_states}")
    if not path.is_file():
        raise FileNotFoundError(f"MODEL: no such model file: {path}")
    if getattr(args, "stamp_plant", None) is not None:
        return _stamp_plant(args, path)
    if args.data is None:
        return _stored_report(args, path)
    return _computed_report(args, path)


def _stamp_plant(args, path) -> int:
    """``report MODEL --stamp-plant P``: record ``P``'s fingerprint in a model file of any kind (metadata only)."""
    from ..io import load_plant_stamp, update_model_file
    from ..fingerprint import plant_fingerprint

    spec = None if str(args.stamp_plant) == "builtin" else args.stamp_plant
    others = [name for name in ("data", "plant", "plot") if getattr(args, name, None) is not None]
    if others:
        raise ValueError(f"--stamp-plant stamps the file and does nothing else; got also --{', --'.join(others)}")
    if inside(path, DATA) and not args.force:
        raise ValueError(f"{path} is a shipped file in the checkout's data/; pass --force to stamp it there")
    stamp = plant_fingerprint(spec)
    old = load_plant_stamp(path)  # a model file of any kind, checked before anything is written
    check_output_path(path, own=MODEL_FILE)
    update_model_file(path, plant=stamp)
    print(f"{path}: records the plant {stamp.plant} (fingerprint {stamp.fingerprint}"
          + (", a family: members of every size match" if stamp.family else "") + ")"
          + ("" if old is None else f"; it recorded {old.plant} ({old.fingerprint})"))
    return 0


def _plant_line(path) -> str:
    from ..io import load_plant_stamp

    stamp = load_plant_stamp(path)
    if stamp is None:
        return "plant: not recorded (the plant it was trained on is unknown)"
    return f"plant: trained on {stamp.plant} (fingerprint {stamp.fingerprint}" + (", a family)" if stamp.family else ")")


def _stored_report(args, path) -> int:
    """``report MODEL`` without ``--data``: the report stored in the file, with what and when it was computed on."""
    from ..io import load_report, model_kind

    if getattr(args, "plot", None) is not None:
        raise ValueError("--plot needs --data: the figure is computed from a held-out dataset")
    kind = model_kind(path)
    if kind != "gnn":
        raise ValueError(f"{path} is a {kind} model; only a GNN model file holds a stability report")
    if args.plant is not None:
        check_model_plant(args, path)
    report = load_report(path)
    if report is None:
        raise ValueError(f"{path} holds no stored stability report; compute one with `gnnmpc-lite report {path} --data "
                         "DATASET` (a held-out dataset of its plant, e.g. data/trunk_eval.npz for the built-in trunk; "
                         "--no-store to print it only)")
    print(f"{path.name}: stored stability report ({report.provenance()}); --data DATASET recomputes it")
    print(f"  {_plant_line(path)}")
    for line in report.lines():
        print(f"  {line}", file=sys.stderr if line.startswith("WARNING") else sys.stdout)
    return 0


def _computed_report(args, path) -> int:
    """``report MODEL --data D``: the report computed on ``D``, stored in the file unless it is shipped or
    ``--no-store``."""
    from ..io import load_model, load_report, update_model_file
    from ..registry import on_plant
    from ..train.stability import plot_stability, rest_from_data, stability_report

    plot = getattr(args, "plot", None)
    if plot is not None:  # checked before any work, like every output path
        check_output_path(plot, plot=True, force=args.force)
    stored = load_model(path)  # a GNN model (the report linearizes it)
    plant = None if args.plant is None else plant_for_structure(args)
    model = stored if plant is None else on_plant(stored, plant, name=str(path))  # a family GNN onto a member
    store, why_not = not args.no_store, ""
    if store and model is not stored:
        store, why_not = False, (f"the report is of the model moved onto the {plant.n_node}-node member, not of "
                                 "the file's")
    if store and inside(path, DATA) and not args.force:  # nothing is written into data/ (not even a probe)
        store, why_not = False, f"{path} is a shipped file in the checkout's data/ (--force stores it there)"
    if store:
        check_output_path(path, own=MODEL_FILE)
    ds = load_dataset_arg(args.data)
    if (ds.x.shape[-2], ds.u.shape[-1]) != (model.graph.n_node, model.nu) or not same_period(ds.dt, model.dt):
        raise ValueError(f"--data {args.data} has M={ds.x.shape[-2]} nodes, nu={ds.u.shape[-1]}, dt={ds.dt} s but "
                         f"{path} has M={model.graph.n_node}, nu={model.nu}, dt={model.dt} s"
                         + ("" if model is stored else " on the plant's member"))
    if plant is not None:
        matching_plant(plant, model.graph.n_node, model.nu, model.dt)
    against = plant_stamp(args) if plant is not None else data_plant_stamp(ds)
    if against is not None:
        check_model_plant(args, path, against)
    rest = plant.rest_state() if plant is not None else rest_from_data(ds.x)
    t0 = time.perf_counter()
    where = f"rest of {Path(args.plant).name}" if plant is not None else "rest from the data's initial states"
    report = dated_report(stability_report(model, rest, ds.x, ds.u, max_states=args.max_states),
                          f"{Path(args.data).name} ({ds.n_traj} trajectories; {where})")
    print(f"{path.name} on {Path(args.data).name} ({ds.n_traj} trajectories; {where}; "
          f"{time.perf_counter() - t0:.1f} s):")
    print(f"  {_plant_line(path)}")
    for line in report.lines():
        print(f"  {line}", file=sys.stderr if line.startswith("WARNING") else sys.stdout)
    if store:
        old = load_report(path)
        update_model_file(path, report=report)  # atomic; the weights and the plant stamp are kept as they are
        print(f"stored in {path}" + ("" if old is None else " (replacing the report it held)"))
    elif why_not:
        print(f"not stored: {why_not}")
    if plot is not None:
        horizon = max(report.horizons_s, default=1.0)
        plot_stability(model, rest, ds.x, ds.u, plot, horizon_s=horizon, tol=report.tol,
                       title=f"{path.name} on {Path(args.data).name}")
        print(f"wrote {plot}")
    return 0
