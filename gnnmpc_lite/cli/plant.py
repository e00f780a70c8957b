"""``gnnmpc-lite plant``: what a plant is (nodes, inputs, bounds, period, fingerprint) and how far its tip reaches
with its input limits, the figure to choose the limits and a reference's size by
(:func:`gnnmpc_lite.sim.workspace.measure_reach`; ``docs/guide/bring_a_plant.md``)."""

from __future__ import annotations

import time

import numpy as np

from .args import closing_plant, plant_from_args, plant_stamp

__all__ = ["cmd_plant", "plant_reach"]


def plant_reach(plant, n_directions: int = 8, limit: float | None = None) -> dict:
    """Steady tip reach of ``plant`` for its input limits (or ``limit``: the bounds ``[-limit, limit]``), in mm.

    Parameters
    ----------
    plant : MujocoPlant
        A trunk-like plant with ``settle`` and inputs in ``(a_x, a_y)`` pairs per segment (``measure_reach``).
    n_directions : int
        Input directions on the limit circle.
    limit : float, optional
        Symmetric bound to measure with instead of the plant's own (its ``u_min``, ``u_max`` are restored).

    Returns
    -------
    dict
        ``min_mm, median_mm, max_mm`` of the reached radius over the directions, ``directions``, ``u_min``,
        ``u_max`` (the bounds measured with, lists).

    Raises
    ------
    ValueError
        A plant without ``settle`` or with an odd number of inputs (not the pairs ``measure_reach`` drives), or a
        ``limit`` that is not a finite number > 0.
    """
    from ..sim.workspace import measure_reach

    if not callable(getattr(plant, "settle", None)) or plant.nu % 2:
        raise ValueError(f"the reach is measured on a simulated trunk-like plant (a MujocoPlant with inputs in (x, y) "
                         f"pairs per segment); got a {type(plant).__name__} with nu={plant.nu}")
    saved = np.array(plant.u_min, float), np.array(plant.u_max, float)
    if limit is not None:
        if not (np.isfinite(limit) and limit > 0):
            raise ValueError(f"`--limit` must be a finite number > 0, got {limit}")
        plant.u_min, plant.u_max = np.full(plant.nu, -float(limit)), np.full(plant.nu, float(limit))
    try:
        _, radius, _ = measure_reach(plant, n_directions=n_directions)
        bounds = np.array(plant.u_min, float).tolist(), np.array(plant.u_max, float).tolist()
    finally:
        plant.u_min, plant.u_max = saved
    r = 1e3 * radius
    return {"min_mm": float(r.min()), "median_mm": float(np.median(r)), "max_mm": float(r.max()),
            "directions": int(n_directions), "u_min": bounds[0], "u_max": bounds[1]}


def _bounds(values) -> str:
    v = np.unique(np.asarray(values, float))
    return f"{v[0]:g}" if v.size == 1 else "[" + ", ".join(f"{x:g}" for x in np.asarray(values, float)) + "]"


def cmd_plant(args) -> int:
    if isinstance(args.directions, bool) or args.directions < 1:
        raise ValueError(f"`--directions` must be an int >= 1, got {args.directions}")
    stamp = plant_stamp(args)
    plant = plant_from_args(args)
    with closing_plant(plant):
        print(f"plant: {stamp.plant}")
        print(f"  nodes M = {plant.n_node}, inputs nu = {plant.nu}, dt = {plant.dt:g} s")
        print(f"  input bounds: u_min {_bounds(plant.u_min)}, u_max {_bounds(plant.u_max)}")
        print(f"  fingerprint {stamp.fingerprint}" + (" (a family: every member size matches)" if stamp.family
                                                      else "") + "; a model trained on it records the same")
        if args.no_reach:
            return 0
        t0 = time.perf_counter()
        reach = plant_reach(plant, args.directions, args.limit)
        with_what = "its bounds" if args.limit is None else f"bounds +-{args.limit:g} (--limit)"
        print(f"tip reach with {with_what}, every segment's input pair at the limit in {reach['directions']} "
              f"directions, held until still ({time.perf_counter() - t0:.0f} s):")
        print(f"  min {reach['min_mm']:.1f} mm, median {reach['median_mm']:.1f} mm, max {reach['max_mm']:.1f} mm "
              "(the min is a radius reached in every direction)")
        print(f"  a tracking reference (--radius-mm) well inside it: e.g. {0.5 * reach['min_mm']:.0f} mm or less; "
              "to reach further, widen u_min/u_max in the plant file (within the actuators' safe range)")
    return 0
