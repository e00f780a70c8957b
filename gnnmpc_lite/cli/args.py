"""The arguments every ``gnnmpc-lite`` command shares: a duration in seconds, the plant of ``--plant`` (with
``--nodes`` for a family generator), a dataset path, and a report dated with what it was computed on."""

from __future__ import annotations

import sys
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .._checks import same_period

__all__ = ["FORCE_PLANT_HELP", "MAX_SECONDS", "NODES_HELP", "check_model_plant", "closing_plant", "data_plant_stamp",
           "dated_report", "duration", "inside", "load_dataset_arg", "matching_plant", "plant_for_structure",
           "plant_from_args", "plant_stamp"]

MAX_SECONDS = 24 * 3600.0  # longest --seconds accepted (a day at 100 Hz is 8.6 million steps)


def duration(value: float, name: str = "--seconds", zero: bool = False) -> float:
    """A duration: finite, > 0 (>= 0 if ``zero``) and at most :data:`MAX_SECONDS`."""
    if not np.isfinite(value) or not (0 <= value if zero else 0 < value) or value > MAX_SECONDS:
        raise ValueError(f"`{name}` must be a finite number of seconds in {'[' if zero else '('}0, "
                         f"{MAX_SECONDS:.0f}], got {value}")
    return float(value)


NODES_HELP = ("with --plant of a family generator (local_trunk, trunk_family): the member's number of discs M "
              "instead of the file's n_node, e.g. --plant data/plants/local_trunk_30.json --nodes 500 (default: the "
              "file's)")


def plant_from_args(args, **plant_kwargs):
    """The plant of ``--plant PATH`` (a plant description JSON, :mod:`gnnmpc_lite.sim.description`; ``--nodes M``
    sets a family generator's member size), else the built-in ``TrunkSim()``; ``plant_kwargs`` go to its
    constructor."""
    path = getattr(args, "plant", None)
    nodes = getattr(args, "nodes", None)
    if nodes is not None and (path is None or str(path) == "hil"):
        raise ValueError(f"--nodes {nodes} needs --plant with a family generator (local_trunk, trunk_family), e.g. "
                         f"data/plants/local_trunk_30.json; got {'the built-in trunk' if path is None else 'hil'}, "
                         "whose nodes are fixed")
    if path is None:
        from ..sim.trunk import TrunkSim

        return TrunkSim(**plant_kwargs)
    if str(path) == "hil":  # the hardware-like trunk (gnnmpc_lite.hardware.profile), not a file
        from ..hardware.profile import hil_profile

        return hil_profile(**plant_kwargs)[0]
    from ..sim.description import load_plant

    try:
        return load_plant(path, **plant_kwargs) if nodes is None else load_plant(path, n_node=nodes, **plant_kwargs)
    except RecursionError as exc:  # 100k nested brackets: the JSON decoder gives up
        raise ValueError(f"plant description {path} is nested too deeply to read ({exc})") from None
    except MemoryError:  # e.g. "input_map": {"repeat": 1e9}
        raise ValueError(f"plant description {path} asks for more memory than there is (check input_map's size "
                         "and repeat)") from None


@contextmanager
def closing_plant(plant):
    """``with closing_plant(plant):`` calls ``plant.close()`` (if it has one) on every exit, normal or not: the
    ``hil`` plant enters its robot (torque on) at the first reset, and its ``close`` switches the torque off."""
    try:
        yield plant
    finally:
        close = getattr(plant, "close", None)
        if callable(close):
            close()


def plant_for_structure(args):
    """The ``--plant`` of a command that reads only its structure (graph, node attributes, inputs, ``dt``) and never
    steps it (``train``, ``evaluate``, ``report``): built and closed at once, so a robot never keeps its port or its
    torque, whatever ends the command afterwards."""
    plant = plant_from_args(args)
    with closing_plant(plant):
        return plant


FORCE_PLANT_HELP = ("use a model file that records another plant than this one (a loud warning; default: refused, "
                    "see gnnmpc_lite.fingerprint)")


def plant_stamp(args):
    """The :class:`~gnnmpc_lite.reports.PlantStamp` of ``--plant`` (the built-in trunk without one; a family
    generator's fingerprint leaves out ``--nodes``)."""
    from ..fingerprint import plant_fingerprint

    return plant_fingerprint(getattr(args, "plant", None))


def data_plant_stamp(ds):
    """The plant a dataset was collected on (:func:`gnnmpc_lite.fingerprint.dataset_plant`), or ``None``."""
    from ..fingerprint import dataset_plant

    return dataset_plant(ds.meta)


def check_model_plant(args, path, plant=None) -> None:
    """Refuse (``PlantMismatchError``, exit code 2) a model file at ``path`` that records another plant than
    ``plant`` (a stamp; default the stamp of ``--plant``) unless ``--force-plant``; warn on stderr when it records
    none, or when it is forced (:func:`gnnmpc_lite.registry.check_plant`)."""
    from ..registry import check_plant

    warning = check_plant(path, plant_stamp(args) if plant is None else plant,
                          force=bool(getattr(args, "force_plant", False)))
    if warning:
        print(warning, file=sys.stderr)


def load_dataset_arg(path, option: str = "--data"):
    """The dataset at ``path``; a missing file is a FileNotFoundError saying how to make one."""
    from ..data import load_dataset

    if not Path(path).is_file():
        raise FileNotFoundError(f"{option}: no dataset at {path}; run `gnnmpc-lite collect --out {path}` first "
                                f"(see `gnnmpc-lite collect --help`)")
    return load_dataset(path)


def dated_report(report, data: str):
    """``report`` with what it was computed on and when (UTC)."""
    import dataclasses
    from datetime import datetime, timezone

    return dataclasses.replace(report, data=data,
                               computed=datetime.now(timezone.utc).isoformat(timespec="seconds"))


def matching_plant(plant, n_node: int, nu: int, dt: float):
    """``plant`` if its nodes, inputs and period match a dataset's or model's, else a ValueError naming both."""
    if (plant.n_node, plant.nu) != (n_node, nu) or not same_period(plant.dt, dt):
        raise ValueError(f"--plant has M={plant.n_node} nodes, nu={plant.nu}, dt={plant.dt} s but the data/model "
                         f"has M={n_node}, nu={nu}, dt={dt} s")
    return plant


def inside(path, folder) -> bool:
    """Whether ``path`` lies in ``folder`` (both resolved)."""
    try:
        Path(path).resolve().relative_to(Path(folder).resolve())
    except ValueError:
        return False
    return True
