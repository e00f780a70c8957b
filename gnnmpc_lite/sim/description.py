r"""Building the plant a description file describes: the model source, the input map, the plant.

A description (``"format": "gnnmpc-lite/plant"``; its schema, limits and checks are
:mod:`~gnnmpc_lite.sim.plant_schema`) is validated in full by :func:`plant_description` before anything is
built. :func:`load_plant` then makes its model source (an MJCF file whose ``<include>`` files and assets resolve
next to it, a ``.mjb`` binary, or the ``asl_trunk`` generator's MJCF) and the input map
(``{"block": B, "repeat": r}`` is :math:`I_r \otimes B`), and returns a :class:`~gnnmpc_lite.sim.plant.MujocoPlant`,
or for the ``trunk``, ``trunk_family``, ``local_trunk`` and ``sheet`` generators their configured plants. Keyword
arguments of :func:`load_plant` (``noise_std``, ``delay_steps``, ``seed``, ...) go to the plant's constructor. The schema's
names are re-exported here.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from .plant_schema import (MAX_DEPTH, MAX_FILE_BYTES, MAX_INPUT_MAP_ENTRIES, MAX_LINKS, MAX_LINKS_ASL, PLANT_FORMAT,
                           PLANT_VERSION, TRUNK_KEYS, plant_description, read_text)

__all__ = ["FAMILY_GENERATORS", "MAX_DEPTH", "MAX_FILE_BYTES", "MAX_INPUT_MAP_ENTRIES", "MAX_LINKS", "MAX_LINKS_ASL",
           "PLANT_FORMAT", "PLANT_VERSION", "load_plant", "mjcf_includes", "plant_description"]


def _input_map(spec):
    if spec is None:
        return None
    if isinstance(spec, dict):
        return np.kron(np.eye(spec["repeat"]), np.asarray(spec["block"], dtype=float))
    return np.asarray(spec, dtype=float)


def mjcf_includes(text: str) -> list:
    """The ``file`` names of an MJCF text's ``<include>`` elements, in order."""
    return re.findall(r"<include\s+file\s*=\s*[\"']([^\"']+)[\"']", text)


def _mjcf_spec(file: Path, path):
    """An ``MjSpec`` of the MJCF ``file`` whose ``<include>`` files and assets resolve next to it.

    Unused ``<extension>`` plugin blocks are dropped first (:func:`~gnnmpc_lite.sim.asl.without_unused_plugins`);
    the include files are then read here, relative to ``file``'s directory as MuJoCo does for a file.
    """
    import mujoco

    from .asl import without_unused_plugins

    text = read_text(file, f"{str(path)!r}: model file")
    stripped = without_unused_plugins(text)
    try:
        if stripped == text:
            return mujoco.MjSpec.from_file(str(file))
        include, queue = {}, mjcf_includes(stripped)
        while queue:
            name = queue.pop()
            if name in include:
                continue
            if len(include) >= 256:
                raise ValueError("more than 256 include files")
            part = without_unused_plugins(read_text(file.parent / name, f"{str(path)!r}: include file"))
            include[name] = part.encode()
            queue.extend(mjcf_includes(part))
        spec = mujoco.MjSpec.from_string(stripped, include=include)
    except ValueError as exc:
        first = str(exc).strip().splitlines()[0][:160] if str(exc).strip() else type(exc).__name__
        raise ValueError(f"{str(path)!r}: model file {str(file)!r} is not a valid MJCF model ({first})") from None
    spec.modelfiledir = str(file.parent)
    return spec


#: Generators whose ``model.args.n_node`` :func:`load_plant`'s ``n_node`` may override: the trunk families.
FAMILY_GENERATORS = ("local_trunk", "trunk_family")


def _nodes(n_node, path, gen) -> int:
    """``load_plant``'s ``n_node``: an int in ``[1, MAX_LINKS]`` for a family generator, else refused by name."""
    if gen not in FAMILY_GENERATORS:
        raise ValueError(f"{str(path)!r}: the number of nodes can be set only for a family generator "
                         f"({', '.join(FAMILY_GENERATORS)}); this plant's model is {gen or 'a model file'!r}")
    if isinstance(n_node, bool) or not isinstance(n_node, (int, np.integer)) or not 1 <= n_node <= MAX_LINKS:
        raise ValueError(f"the number of nodes must be an int in [1, {MAX_LINKS}], got {n_node!r}")
    return int(n_node)


def load_plant(path, *, n_node: int | None = None, **plant_kwargs):
    r"""Build the plant a description file describes (module docstring).

    Parameters
    ----------
    path : str or path
        The ``.json`` plant description.
    n_node : int, optional
        For a family generator (:data:`FAMILY_GENERATORS`): the member's number of discs instead of the file's
        ``model.args.n_node`` (``gnnmpc-lite --nodes M``); any other plant refuses it (``ValueError``).
    **plant_kwargs
        Constructor options of the plant (``noise_std``, ``delay_steps``, ``seed``, ``strict``, ...).
        ``reset_perturbation=p`` (rad, default 0) makes every ``reset()`` start from the rest pose with each ball,
        hinge and slide joint moved by a random rotation (rotation-vector components N(0, p^2 / n_joint)), zero
        velocity: the starting states of ``gnnmpc-lite collect --free-decay --perturbation p``.

    Returns
    -------
    MujocoPlant
        A ``TrunkSim`` for the ``trunk`` and ``trunk_family`` generators.

    Raises
    ------
    ValueError, TypeError
        A malformed description, naming the file and the field (never quoting the file's contents).
    """
    desc = plant_description(path)
    model = desc["model"]
    gen, args = model.get("generator"), dict(model.get("args", {}))
    if n_node is not None:
        args["n_node"] = _nodes(n_node, path, gen)
    if gen in ("trunk", "trunk_family", "local_trunk", "sheet"):
        extra = set(desc) - TRUNK_KEYS - {"_dir"}
        if extra:
            raise ValueError(f"{str(path)!r}: generator {gen!r} sets its own {sorted(extra)}; allowed keys: "
                             f"{sorted(TRUNK_KEYS)}")
        if gen == "sheet":
            from .sheet_family import SheetParams, sheet

            nx, ny = args.pop("nx"), args.pop("ny", None)
            return sheet(nx, ny, SheetParams(**args), **plant_kwargs)
        if gen == "local_trunk":
            from .local_family import LocalTrunkParams, local_trunk

            n_node = args.pop("n_node", None)
            return local_trunk(n_node, LocalTrunkParams(**args), **plant_kwargs)
        if gen == "trunk":
            from .mjcf import TrunkParams
            from .trunk import TrunkSim

            if isinstance(args.get("segment_ends"), list):
                args["segment_ends"] = tuple(args["segment_ends"])
            try:
                params = TrunkParams(**args)
            except TypeError as exc:
                raise TypeError(f"{str(path)!r}: \"model.args\": {exc}") from None
            return TrunkSim(nodes=desc.get("n_node", 4), params=params, **plant_kwargs)
        from .serial_family import trunk_family

        return trunk_family(**args, **plant_kwargs)
    if "nodes" not in desc:
        raise ValueError(f"{str(path)!r}: \"nodes\" (body or site names) must be given for a {gen or 'path'} model")
    if gen == "asl_trunk":
        from .asl import asl_trunk_mjcf, without_unused_plugins

        try:
            source = without_unused_plugins(asl_trunk_mjcf(**args))
        except TypeError as exc:
            raise TypeError(f"{str(path)!r}: \"model.args\": {exc}") from None
    else:
        file = Path(model["path"])
        file = file if file.is_absolute() else desc["_dir"] / file
        if not file.is_file():
            raise ValueError(f"{str(path)!r}: model file not found: {str(file.resolve())!r} (\"model.path\" is "
                             f"{model['path']!r}, relative to the description's folder)")
        if file.suffix == ".mjb":
            import mujoco

            try:
                source = mujoco.MjModel.from_binary_path(str(file))
            except ValueError:
                raise ValueError(f"{str(path)!r}: model file {str(file)!r} is not a valid MuJoCo binary (.mjb)") from None
        else:
            source = _mjcf_spec(file, path)
    from .plant import MujocoPlant

    return MujocoPlant(source, list(desc["nodes"]), _input_map(desc.get("input_map")), desc.get("u_min"),
                       desc.get("u_max"), desc.get("dt"), base=desc.get("base"), **plant_kwargs)
