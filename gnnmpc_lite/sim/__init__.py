"""Simulated plants and input signals.

``MujocoPlant`` (any MJCF as a plant), ``TrunkSim`` (the trunk, a configured ``MujocoPlant``), the ASL trunk
the trunk family, the local trunk family and the sheet are loaded lazily on first attribute access, so
``import gnnmpc_lite.sim`` and the excitation signals work without ``mujoco`` installed.
"""

from .excitation import quasi_periodic, random_walk
from .mjcf import TrunkParams, trunk_mjcf, trunk_spec

__all__ = [
    "MujocoPlant", "PlantState", "TrunkParams", "TrunkSim", "TrunkState", "asl_trunk", "default_nodes",
    "family_params", "load_plant", "quasi_periodic", "random_walk", "trunk_family", "trunk_mjcf", "trunk_spec",
    "LocalTrunkParams", "SheetParams", "local_trunk", "sheet",
]

_LAZY = {"TrunkSim": "trunk", "TrunkState": "trunk", "default_nodes": "trunk", "MujocoPlant": "plant",
         "PlantState": "plant", "load_plant": "description", "asl_trunk": "asl", "trunk_family": "serial_family",
         "family_params": "serial_family", "LocalTrunkParams": "local_family", "local_trunk": "local_family",
         "SheetParams": "sheet_family", "sheet": "sheet_family"}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
