r"""The fingerprint of a plant: a hash of its canonical description, which a model file records at ``train``.

The same plant gives the same fingerprint however its description is written, and another plant a different one:

* ``None`` (the CLI's built-in trunk, ``TrunkSim()``) and a description with the ``trunk`` generator are hashed
  as ``{"generator": "trunk", "args": every TrunkParams field, "n_node": M}``, so ``data/plants/trunk.json``
  (``"args": {}``) is the built-in trunk;
* a family generator (``local_trunk``, ``trunk_family``) is hashed without its size: the generator and its other
  arguments (``local_trunk``: every :class:`~gnnmpc_lite.sim.local_family.LocalTrunkParams` field), so a member of
  any size matches the family a model was trained on (``family`` is then true);
* ``asl_trunk`` is hashed by the MJCF text its arguments generate, a ``{"path": ...}`` model by the bytes of the
  file and of its ``<include>`` files (meshes and other assets are not read), each with the description's
  ``nodes``, ``input_map``, ``u_min``, ``u_max``, ``dt`` and ``base``;
* ``"hil"`` (the hardware-like trunk, :func:`~gnnmpc_lite.hardware.profile.hil_profile`) by every
  :class:`~gnnmpc_lite.hardware.profile.HILProfile` and ``TrunkParams`` default.

``name``, ``description``, ``format`` and ``version`` do not count; every number is compared as a float
(``3`` and ``3.0`` are one value). Constructor options that are not in a description (``noise_std``,
``delay_steps``, ...) do not count either. The fingerprint is the first 16 hex digits of the SHA-256 of the
canonical JSON.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

from .reports import PlantStamp

__all__ = ["FAMILY_GENERATORS", "canonical_plant", "dataset_plant", "plant_fingerprint"]

#: Generators whose member size is not part of the fingerprint.
FAMILY_GENERATORS = ("local_trunk", "trunk_family")


def _numbers_as_floats(value):
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, (int, float)):
        return float(value)
    if isinstance(value, dict):
        return {str(k): _numbers_as_floats(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_numbers_as_floats(v) for v in value]
    if hasattr(value, "tolist"):  # a numpy scalar or array
        return _numbers_as_floats(value.tolist())
    raise TypeError(f"cannot fingerprint a {type(value).__name__}")


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _trunk(args: dict, n_node) -> dict:
    from .sim.mjcf import TrunkParams

    args = dict(args)
    if isinstance(args.get("segment_ends"), list):
        args["segment_ends"] = tuple(args["segment_ends"])
    return {"generator": "trunk", "args": dataclasses.asdict(TrunkParams(**args)), "n_node": n_node}


def _files(file: Path) -> dict:
    """``{name: sha256}`` of an MJCF file and the ``<include>`` files it names, resolved next to it."""
    from .sim.description import mjcf_includes
    from .sim.plant_schema import read_text

    out = {"": _sha256(file.read_bytes())}
    if file.suffix == ".mjb":
        return out
    queue = mjcf_includes(read_text(file, "model file"))
    while queue:
        name = queue.pop()
        if name in out or len(out) > 256:
            continue
        part = file.parent / name
        out[name] = _sha256(part.read_bytes()) if part.is_file() else "missing"
        if part.is_file():
            queue.extend(mjcf_includes(read_text(part, "include file")))
    return out


def canonical_plant(plant=None) -> tuple[dict, bool, str]:
    """``(canonical description, family, name)`` of ``plant``: ``None`` (the built-in trunk), ``"hil"`` or the path of
    a plant description JSON (module docstring). The description is validated as :func:`load_plant` does."""
    if plant is None:
        return {"model": _trunk({}, 4)}, False, "the built-in trunk (TrunkSim())"
    from .hardware.profile import HILProfile

    if str(plant) == "hil" or isinstance(plant, HILProfile):
        from .sim.mjcf import TrunkParams

        profile = plant if isinstance(plant, HILProfile) else HILProfile()
        changes = profile.changes()
        name = "hil (the hardware-like trunk)" + (f" with {changes}" if changes else "")
        return {"hil": dataclasses.asdict(profile), "trunk": dataclasses.asdict(TrunkParams())}, False, name
    from .sim.description import plant_description

    desc = plant_description(plant)
    model = desc["model"]
    gen, args = model.get("generator"), dict(model.get("args", {}))
    name = f"{plant} ({desc['name']})" if desc.get("name") else str(plant)
    family = gen in FAMILY_GENERATORS
    if gen == "trunk":
        return {"model": _trunk(args, desc.get("n_node", 4))}, False, name
    if gen == "local_trunk":
        from .sim.local_family import LocalTrunkParams

        args.pop("n_node", None)
        full = dataclasses.asdict(LocalTrunkParams(**args))
        if full["tip_mass_factor"] == 1.0:  # the uniform trunk hashes as before the field existed
            del full["tip_mass_factor"]
        return {"model": {"generator": gen, "args": full}}, True, name
    if gen == "sheet":  # a family of every size: the fingerprint leaves out nx and ny
        from .sim.sheet_family import SheetParams

        args.pop("nx", None), args.pop("ny", None)
        return {"model": {"generator": gen, "args": dataclasses.asdict(SheetParams(**args))}}, True, name
    if family:
        args.pop("n_node", None)
        return {"model": {"generator": gen, "args": args}}, True, name
    if gen == "asl_trunk":
        from .sim.asl import asl_trunk_mjcf

        source = {"generator": gen, "mjcf_sha256": _sha256(asl_trunk_mjcf(**args).encode())}
    else:
        file = Path(model["path"])
        file = file if file.is_absolute() else desc["_dir"] / file
        if not file.is_file():
            raise ValueError(f"{str(plant)!r}: model file not found: {str(file.resolve())!r} (\"model.path\" is "
                             f"{model['path']!r}, relative to the description's folder)")
        source = {"files": _files(file), "suffix": file.suffix}
    rest = {k: desc.get(k) for k in ("nodes", "input_map", "u_min", "u_max", "dt", "base")}
    return {"model": source, **rest}, family, name


def plant_fingerprint(plant=None) -> PlantStamp:
    """The :class:`~gnnmpc_lite.reports.PlantStamp` of ``plant`` (``None``: the built-in trunk; ``"hil"`` or a
    :class:`~gnnmpc_lite.hardware.profile.HILProfile`, the hardware-like trunk with that profile; or a plant
    description path): its fingerprint (module docstring), its name and whether it is a family.

    Examples
    --------
    >>> plant_fingerprint("data/plants/trunk.json").fingerprint == plant_fingerprint().fingerprint  # doctest: +SKIP
    True
    """
    canonical, family, name = canonical_plant(plant)
    text = json.dumps(_numbers_as_floats(canonical), sort_keys=True, separators=(",", ":"))
    from .hardware.profile import HILProfile

    hil = plant is not None and (isinstance(plant, HILProfile) or str(plant) == "hil")
    wraps = plant_fingerprint(None).fingerprint if hil else None
    return PlantStamp(fingerprint=_sha256(text.encode())[:16], plant=name, family=family, wraps=wraps)


def dataset_plant(meta: dict) -> PlantStamp | None:
    """The plant a dataset was collected on, from its ``meta``: the stamp ``gnnmpc-lite collect`` records
    (``meta["plant_stamp"]``), else the built-in trunk for ``meta["plant"] == "TrunkSim()"``; ``None`` when unknown."""
    stamp = meta.get("plant_stamp")
    if isinstance(stamp, dict):
        try:
            return PlantStamp(**stamp)
        except (TypeError, ValueError):
            return None
    return plant_fingerprint() if meta.get("plant") == "TrunkSim()" else None
