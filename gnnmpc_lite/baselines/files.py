"""The Table I baselines' model files: each kind under its own format tag, through the same versioned ``.npz``
layer as the GNN (:mod:`gnnmpc_lite.io`: atomic writes, checksums, validation on load, no pickle).

:func:`gnnmpc_lite.registry.load_any` loads a model of any kind, GNN included, by the file's format tag.
"""

from __future__ import annotations

import json
from pathlib import Path

from ..io import BASELINE_FORMATS, MODEL_VERSION, load_arrays, save_arrays
from ..reports import PlantStamp
from . import koopman
from . import mlp_model
from . import ssm

__all__ = ["codec", "load_baseline", "save_baseline"]


def codec(kind: str):
    """``(to_arrays, from_arrays)`` of a baseline kind."""
    return {"mlp": (mlp_model.mlp_arrays, mlp_model.mlp_from_arrays),
            "koopman": (koopman.koopman_arrays, koopman.koopman_from_arrays),
            "ssm": (ssm.ssm_arrays, ssm.ssm_from_arrays)}[kind]


def save_baseline(path, model, plant=None) -> Path:
    """Save a baseline model (its ``kind`` attribute: ``mlp``, ``koopman`` or ``ssm``) under its own format tag;
    ``plant`` (a :class:`~gnnmpc_lite.reports.PlantStamp`) records the plant it was trained on
    (:func:`gnnmpc_lite.io.load_plant_stamp`)."""
    kind = getattr(model, "kind", None)
    if kind not in BASELINE_FORMATS:
        raise TypeError(f"`model` must be an MLPDynamics, KoopmanModel or SSMModel, got {type(model).__name__}")
    to_arrays, _ = codec(kind)
    arrays = dict(to_arrays(model))
    if plant is not None:
        if not isinstance(plant, PlantStamp):
            raise TypeError(f"`plant` must be a PlantStamp, got {type(plant).__name__}")
        arrays["plant"] = plant.to_json()
    return save_arrays(path, arrays, fmt=BASELINE_FORMATS[kind], version=MODEL_VERSION)


def load_baseline(path, kind: str):
    """Load a baseline of ``kind``; a file of another kind (or a GNN) is refused by its format tag."""
    if kind not in BASELINE_FORMATS:
        raise ValueError(f"`kind` must be one of {sorted(BASELINE_FORMATS)}, got {kind!r}")
    a = load_arrays(path, fmt=BASELINE_FORMATS[kind], versions=(MODEL_VERSION,))
    _, from_arrays = codec(kind)
    try:
        return from_arrays(a)
    except (KeyError, TypeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path} is a {BASELINE_FORMATS[kind]} file with missing or malformed entries: {exc!r}") from exc
    except ValueError as exc:
        raise ValueError(f"{path} holds an inconsistent {kind} model: {exc}") from exc
