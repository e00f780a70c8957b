r"""The plant description file's schema: its format, its limits and the validation of every field, before any build.

Format (``"format": "gnnmpc-lite/plant"``, ``"version": 1``); paths are relative to the JSON file::

    {"format": "gnnmpc-lite/plant", "version": 1, "name": "asl_trunk",
     "model": {"generator": "asl_trunk", "args": {"n_segments": 3, "links_per_segment": 10}},
     "nodes": ["link_8", "link_15", "link_23", "link_30"],
     "input_map": {"block": [[1, 0], [-1, 0], [0, 1], [0, -1]], "repeat": 3},
     "u_min": -3.0, "u_max": 3.0, "dt": 0.01}

``model`` is one of

* ``{"path": "robot.xml"}`` (MJCF or ``.mjb``; an MJCF's ``<include>`` files and assets resolve next to it) or
  ``{"generator": "asl_trunk", "args": {...}}`` (:func:`~gnnmpc_lite.sim.asl.asl_trunk_mjcf`, at most
  :data:`MAX_LINKS_ASL` links): a :class:`~gnnmpc_lite.sim.plant.MujocoPlant` with the file's ``nodes``
  (required, a list of body or site names), ``input_map`` (a ``(model.nu, nu)`` matrix, or
  ``{"block": B, "repeat": r}`` for ``kron(I_r, B)``, ``r`` a positive int; at most :data:`MAX_INPUT_MAP_ENTRIES`
  entries; default identity), ``u_min``/``u_max`` (number or list; default from ``ctrlrange``), ``dt`` (default the
  timestep), ``base`` (body/site name, optional);
* ``{"generator": "trunk", "args": {TrunkParams fields}}``: our ``TrunkSim`` with ``n_node`` nodes (default 4);
* ``{"generator": "trunk_family", "args": {"n_node": M}}``: the family member :func:`~gnnmpc_lite.sim.serial_family.trunk_family`;
* ``{"generator": "local_trunk", "args": {"n_node": M, LocalTrunkParams fields}}``: the local family's member
  :func:`~gnnmpc_lite.sim.local_family.local_trunk` (``trunk``, ``trunk_family`` and ``local_trunk``: at most
  :data:`MAX_LINKS` discs);
* ``{"generator": "sheet", "args": {"nx": nx, "ny": ny, SheetParams fields}}``: the ``nx`` x ``ny`` sheet
  :func:`~gnnmpc_lite.sim.sheet_family.sheet` (sides in ``[3, 32]``, ``ny`` default ``nx``).

Other keys are refused by name, at the top level and inside ``"model"``. Every value is checked for its type
and range here, before any model is built, and an error names the field (``"input_map.repeat"``) without quoting
the file: a long string or a large structure is shown by its type and size only. Files above
:data:`MAX_FILE_BYTES` and JSON nested deeper than :data:`MAX_DEPTH` are refused. A file that passes is built by
:func:`~gnnmpc_lite.sim.description.load_plant`.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

__all__ = ["MAX_DEPTH", "MAX_FILE_BYTES", "MAX_INPUT_MAP_ENTRIES", "MAX_LINKS", "MAX_LINKS_ASL", "PLANT_FORMAT",
           "PLANT_VERSION", "TRUNK_KEYS", "plant_description", "read_text"]

PLANT_FORMAT = "gnnmpc-lite/plant"
PLANT_VERSION = 1
MAX_FILE_BYTES = 1 << 20  # a description (or an MJCF it names) larger than 1 MiB is refused unread
MAX_DEPTH = 64  # JSON nesting deeper than this is refused (a description needs 4)
MAX_INPUT_MAP_ENTRIES = 1 << 20
MAX_LINKS = 1000  # discs of a "trunk" or "trunk_family" generator
MAX_LINKS_ASL = 480  # links of the "asl_trunk" generator (MJCF nesting limit)
_KEYS = {"format", "version", "name", "model", "nodes", "input_map", "u_min", "u_max", "dt", "base", "n_node",
         "description"}
#: The top-level keys a file with the "trunk", "trunk_family", "local_trunk" or "sheet" generator may have (it sets the
#: rest).
TRUNK_KEYS = {"format", "version", "name", "model", "n_node", "description"}
_GENERATORS = ("asl_trunk", "trunk", "trunk_family", "local_trunk", "sheet")


def _shown(value) -> str:
    """A short description of a value from the file: short scalars as they are, anything else by type and size."""
    if value is None or isinstance(value, (bool, int, float)):
        text = repr(value)
        return text if len(text) <= 24 else f"a number of {len(text)} digits"
    if isinstance(value, str):
        return repr(value) if len(value) <= 24 else f"a string of {len(value)} characters"
    if isinstance(value, list):
        return f"a list of {len(value)} entries"
    if isinstance(value, dict):
        return f"an object with {len(value)} keys"
    return type(value).__name__


def _keys(keys) -> list:
    """Keys from the file for a message: sorted, at most six, each cut to 20 characters."""
    return sorted(k if len(k) <= 24 else k[:20] + "..." for k in keys)[:6]


def _depth(obj, limit: int) -> int:
    """Nesting depth of a parsed JSON value, stopping (iteratively) once ``limit`` is passed."""
    stack, deepest = [(obj, 1)], 0
    while stack:
        node, d = stack.pop()
        deepest = max(deepest, d)
        if deepest > limit:
            return deepest
        if isinstance(node, dict):
            stack.extend((v, d + 1) for v in node.values())
        elif isinstance(node, list):
            stack.extend((v, d + 1) for v in node)
    return deepest


def read_text(path: Path, what: str) -> str:
    """The UTF-8 text of ``path`` (at most MAX_FILE_BYTES), or a ValueError naming the file and never its content."""
    if not path.is_file():
        raise ValueError(f"{what} not found: {str(path)!r}")
    size = path.stat().st_size
    if size > MAX_FILE_BYTES:
        raise ValueError(f"{what} {str(path)!r} has {size} bytes; at most {MAX_FILE_BYTES} are read")
    try:
        return path.read_bytes().decode("utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"{what} {str(path)!r} is not UTF-8 text") from None


def _number(desc, key, path, *, positive=False):
    v = desc[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise TypeError(f"{str(path)!r}: \"{key}\" must be a number, got {_shown(v)}")
    if not math.isfinite(v) or (positive and not v > 0):
        raise ValueError(f"{str(path)!r}: \"{key}\" must be a finite number{' > 0' if positive else ''}, got {v!r}")
    return float(v)


def _int(value, key, path, low=1, high=None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"{str(path)!r}: \"{key}\" must be an int, got {_shown(value)}")
    if value < low or (high is not None and value > high):
        raise ValueError(f"{str(path)!r}: \"{key}\" must be an int in [{low}, {high if high else 'inf'}], got "
                         f"{_shown(value)}")
    return value


def _matrix(value, key, path) -> np.ndarray:
    """A JSON list of equal-length lists of finite numbers as a float (rows, cols) array."""
    if not isinstance(value, list) or not value or not all(isinstance(r, list) and r for r in value):
        raise TypeError(f"{str(path)!r}: \"{key}\" must be a non-empty list of non-empty lists of numbers, "
                        f"got {_shown(value)}")
    if len({len(r) for r in value}) != 1:
        raise ValueError(f"{str(path)!r}: \"{key}\" rows must all have the same length, got lengths "
                         f"{sorted({len(r) for r in value})[:6]}")
    if len(value) * len(value[0]) > MAX_INPUT_MAP_ENTRIES:
        raise ValueError(f"{str(path)!r}: \"{key}\" has more than {MAX_INPUT_MAP_ENTRIES} entries")
    for i, row in enumerate(value):
        for j, x in enumerate(row):
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                raise TypeError(f"{str(path)!r}: \"{key}[{i}][{j}]\" must be a number, got {_shown(x)}")
            if not math.isfinite(x):
                raise ValueError(f"{str(path)!r}: \"{key}[{i}][{j}]\" must be finite, got {x!r}")
    return np.array(value, dtype=float)


def _check_fields(desc: dict, path) -> None:
    """Types and ranges of every top-level field except ``model`` (module docstring), each refused by name."""
    for key in ("name", "description", "base"):
        if key in desc and not isinstance(desc[key], str):
            raise TypeError(f"{str(path)!r}: \"{key}\" must be a string, got {_shown(desc[key])}")
    if "nodes" in desc:
        nodes = desc["nodes"]
        if not isinstance(nodes, list) or not nodes:
            raise TypeError(f"{str(path)!r}: \"nodes\" must be a non-empty list of body or site names, got "
                            f"{_shown(nodes)}")
        for i, name in enumerate(nodes):
            if not isinstance(name, str):
                raise TypeError(f"{str(path)!r}: \"nodes[{i}]\" must be a body or site name (string), got "
                                f"{_shown(name)}")
    if "n_node" in desc:
        _int(desc["n_node"], "n_node", path, 1, MAX_LINKS)
    if "dt" in desc:
        _number(desc, "dt", path, positive=True)
    for key in ("u_min", "u_max"):
        if key in desc:
            if isinstance(desc[key], list):
                _matrix([desc[key]], key, path)
            else:
                _number(desc, key, path)
    spec = desc.get("input_map")
    if isinstance(spec, dict):
        if set(spec) != {"block", "repeat"}:
            raise ValueError(f"{str(path)!r}: \"input_map\" as an object must have exactly \"block\" and \"repeat\", "
                             f"got keys {_keys(spec)}")
        block = _matrix(spec["block"], "input_map.block", path)
        repeat = _int(spec["repeat"], "input_map.repeat", path, 1, MAX_INPUT_MAP_ENTRIES)
        if block.size * repeat * repeat > MAX_INPUT_MAP_ENTRIES:
            raise ValueError(f"{str(path)!r}: \"input_map.repeat\" = {repeat} makes a {block.shape[0] * repeat} x "
                             f"{block.shape[1] * repeat} map; at most {MAX_INPUT_MAP_ENTRIES} entries")
    elif spec is not None:
        _matrix(spec, "input_map", path)


def _check_model(model, path) -> None:
    if not isinstance(model, dict) or len({"path", "generator"} & set(model)) != 1:
        raise ValueError(f"{str(path)!r}: \"model\" must be an object with either \"path\" or \"generator\", "
                         f"got {_shown(model)}")
    allowed = {"path"} if "path" in model else {"generator", "args"}
    unknown = set(model) - allowed
    if unknown:
        raise ValueError(f"{str(path)!r}: unknown key(s) in \"model\": {_keys(unknown)}; allowed: {sorted(allowed)}")
    if "path" in model:
        if not isinstance(model["path"], str) or not model["path"]:
            raise TypeError(f"{str(path)!r}: \"model.path\" must be a file name (string), got {_shown(model['path'])}")
        return
    gen, args = model["generator"], model.get("args", {})
    if not isinstance(gen, str) or gen not in _GENERATORS:
        raise ValueError(f"{str(path)!r}: \"model.generator\" must be 'asl_trunk', 'trunk', 'trunk_family', "
                         f"'local_trunk' or 'sheet', got {_shown(gen)}")
    if not isinstance(args, dict):
        raise TypeError(f"{str(path)!r}: \"model.args\" must be an object, got {_shown(args)}")
    if gen == "asl_trunk":
        import inspect

        from .asl import asl_trunk_mjcf

        known = set(inspect.signature(asl_trunk_mjcf).parameters)
    elif gen == "trunk":
        from dataclasses import fields

        from .mjcf import TrunkParams

        known = {f.name for f in fields(TrunkParams)}
    elif gen == "local_trunk":
        from dataclasses import fields

        from .local_family import LocalTrunkParams

        known = {"n_node"} | {f.name for f in fields(LocalTrunkParams)}
    elif gen == "sheet":
        from dataclasses import fields

        from .sheet_family import SheetParams

        known = {"nx", "ny"} | {f.name for f in fields(SheetParams)}
    else:
        known = {"n_node", "cache"}
    unknown = set(args) - known
    if unknown:
        raise ValueError(f"{str(path)!r}: unknown key(s) in \"model.args\" of {gen!r}: {_keys(unknown)}; allowed: "
                         f"{sorted(known)}")
    for k, v in args.items():
        if isinstance(v, (list, dict)) and not (gen == "trunk" and k == "segment_ends"):
            raise TypeError(f"{str(path)!r}: \"model.args.{k}\" must be a number or a string, got {_shown(v)}")
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"{str(path)!r}: \"model.args.{k}\" must be finite, got {v!r}")
        if isinstance(v, str) and len(v) > 24:  # names such as "implicitfast": a long string is not one
            raise ValueError(f"{str(path)!r}: \"model.args.{k}\" must be a short name, got {_shown(v)}")
    if gen == "sheet":
        from .sheet_family import MAX_SIDE, MIN_SIDE

        if "nx" not in args:
            raise ValueError(f"{str(path)!r}: \"model.args\" of 'sheet' must hold \"nx\" (and optionally \"ny\"), got "
                             f"keys {_keys(args)}")
        for k in ("nx", "ny"):
            if k in args:
                _int(args[k], f"model.args.{k}", path, MIN_SIDE, MAX_SIDE)
        return
    if gen == "local_trunk":
        if "n_node" in args:
            _int(args["n_node"], "model.args.n_node", path, 1, MAX_LINKS)
        return
    if gen == "trunk_family":
        if "n_node" not in args:
            raise ValueError(f"{str(path)!r}: \"model.args\" of 'trunk_family' must hold \"n_node\" (and optionally "
                             f"\"cache\"), got keys {_keys(args)}")
        _int(args["n_node"], "model.args.n_node", path, 1, MAX_LINKS)
        if not isinstance(args.get("cache", True), bool):
            raise TypeError(f"{str(path)!r}: \"model.args.cache\" must be true or false, got {_shown(args['cache'])}")
        return
    limit = MAX_LINKS_ASL if gen == "asl_trunk" else MAX_LINKS
    n = 1
    for k in ("n_segments", "links_per_segment"):
        if k in args:
            n *= _int(args[k], f"model.args.{k}", path, 1, limit)
        else:
            n *= 3 if k == "n_segments" else 10
    if n > limit:
        raise ValueError(f"{str(path)!r}: \"model.args\" n_segments x links_per_segment = {n} links; at most {limit}")
    if gen == "trunk" and "control_substeps" in args:
        from .mjmodel import MAX_SUBSTEPS

        _int(args["control_substeps"], "model.args.control_substeps", path, 1, MAX_SUBSTEPS)


def plant_description(path) -> dict:
    """Read and validate a plant description (module docstring); returns the dict with ``_dir`` added.

    Raises ``ValueError`` (or ``TypeError`` for a value of the wrong type) naming the file and the field.
    """
    path = Path(path)
    text = read_text(path, "plant description")
    try:
        desc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"plant description {str(path)!r} is not valid JSON: {exc.msg} at line {exc.lineno} "
                         f"column {exc.colno}") from None
    except RecursionError:
        raise ValueError(f"plant description {str(path)!r} is nested too deeply (at most {MAX_DEPTH} levels)") from None
    if _depth(desc, MAX_DEPTH) > MAX_DEPTH:
        raise ValueError(f"plant description {str(path)!r} is nested too deeply (at most {MAX_DEPTH} levels)")
    if not isinstance(desc, dict) or desc.get("format") != PLANT_FORMAT:
        got = _shown(desc.get("format")) if isinstance(desc, dict) else _shown(desc)
        raise ValueError(f"{str(path)!r} must be a JSON object with \"format\": {PLANT_FORMAT!r}, got {got}")
    version = desc.get("version")
    if isinstance(version, bool) or not isinstance(version, int) or version != PLANT_VERSION:
        raise ValueError(f"{str(path)!r}: plant description version must be {PLANT_VERSION} (the int "
                         f"\"version\": {PLANT_VERSION}), got {_shown(version)}")
    unknown = set(desc) - _KEYS
    if unknown:
        raise ValueError(f"{str(path)!r}: unknown key(s) {_keys(unknown)}; allowed: {sorted(_KEYS)}")
    _check_model(desc.get("model"), path)
    _check_fields(desc, path)
    desc["_dir"] = path.parent
    return desc
