r"""Compiled trunk models cached as MuJoCo binaries (``.mjb``) in a user cache folder.

Compiling a long serial chain is slow (MuJoCo's ``setConst`` grows about cubically with the chain: ~50 s for
1000 discs), loading its binary is fast (well under a second). :func:`cached_model` compiles a trunk once and
stores the binary as ``trunk-<key>.mjb``, where ``key`` hashes everything the model depends on: the
``TrunkParams``, the obstacle options, the generator's source (``mjcf.py``) and the MuJoCo version (binaries
are version-specific). The folder is ``$GNNMPC_CACHE_DIR``, else ``$XDG_CACHE_HOME/gnnmpc-lite``, else
``~/.cache/gnnmpc-lite``. Files are written atomically (temporary file, then rename), so concurrent writers
are safe: the last rename wins and every reader sees a complete file.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict
from pathlib import Path

import numpy as np

__all__ = ["cache_dir", "cache_key", "cached_model", "cached_path"]


def cache_dir() -> Path:
    """The cache folder (module docstring); not created here."""
    if os.environ.get("GNNMPC_CACHE_DIR"):
        return Path(os.environ["GNNMPC_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "gnnmpc-lite"


def cache_key(params, n_obstacles: int = 0, obstacle_contact: bool = False) -> str:
    """Hex key (16 digits) of a compiled trunk: params, obstacle options, generator source, MuJoCo version."""
    import mujoco

    from . import mjcf
    from .mjcf import TrunkParams

    if not isinstance(params, TrunkParams):
        raise TypeError(f"`params` must be a TrunkParams, got {type(params).__name__}")
    blob = json.dumps({"params": asdict(params), "n_obstacles": int(n_obstacles),
                       "obstacle_contact": bool(obstacle_contact), "mujoco": mujoco.__version__,
                       "generator": hashlib.sha256(Path(mjcf.__file__).read_bytes()).hexdigest()},
                      sort_keys=True, default=list)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def cached_path(params, n_obstacles: int = 0, obstacle_contact: bool = False, directory=None) -> Path:
    """Where :func:`cached_model` keeps this trunk's binary."""
    folder = cache_dir() if directory is None else Path(directory)
    return folder / f"trunk-{cache_key(params, n_obstacles, obstacle_contact)}.mjb"


def cached_model(params, n_obstacles: int = 0, obstacle_contact: bool = False, directory=None):
    """The compiled ``trunk_spec(params, n_obstacles, obstacle_contact)``, loaded from the cache if there.

    A missing or unreadable binary is (re)compiled and written atomically.

    Returns
    -------
    mujoco.MjModel
    """
    import mujoco

    from ..io import write_atomic
    from .mjcf import trunk_spec

    path = cached_path(params, n_obstacles, obstacle_contact, directory)
    if path.is_file():
        try:
            return mujoco.MjModel.from_binary_path(str(path))
        except ValueError:  # truncated or foreign file: rebuild it below
            pass
    model = trunk_spec(params, n_obstacles, obstacle_contact).compile()
    buf = np.empty(mujoco.mj_sizeModel(model), dtype=np.uint8)
    mujoco.mj_saveModel(model, None, buf)
    try:
        write_atomic(path, buf.tobytes())
    except OSError:  # a read-only cache must not stop the simulation
        pass
    return model
