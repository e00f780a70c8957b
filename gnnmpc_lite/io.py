"""Versioned ``.npz`` files for models and datasets: no pickle, atomic writes, validation on load.

Every file carries a ``format`` string (``"gnnmpc-lite/model"`` or ``"gnnmpc-lite/dataset"``) and an integer
``version``. Writes go to a temporary file in the target directory, are flushed to disk and then moved into
place with :func:`os.replace`, so a reader never sees a half-written file.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from .errors import NonFiniteError
from .gnn.model import GNNConfig, GNNDynamics, Normalization
from .gnn.graph import Graph
from .gnn.mlp import MLP
from .reports import PlantStamp, StabilityReport

__all__ = ["save_model", "load_model", "load_report", "load_plant_stamp", "update_model_file", "save_arrays", "load_arrays", "read_scalar", "atomic_open",
           "write_atomic", "save_figure", "MODEL_FORMAT", "MODEL_VERSION", "BASELINE_FORMATS", "model_kind"]

MODEL_FORMAT = "gnnmpc-lite/model"
MODEL_VERSION = 1
#: Format tags of the Table I baselines (:mod:`gnnmpc_lite.baselines`), one kind each; version ``MODEL_VERSION``.
BASELINE_FORMATS = {"mlp": "gnnmpc-lite/mlp-model", "koopman": "gnnmpc-lite/koopman-model",
                    "ssm": "gnnmpc-lite/ssm-model"}


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_open(path, mode: str = "wb", **kwargs):
    """Open a temporary file next to ``path`` for writing; on success it is fsynced and moved onto ``path``.

    ``mode`` is ``"wb"`` or ``"w"`` (``kwargs`` such as ``newline`` go to :func:`open`). Parent directories are
    created; an existing directory at ``path`` is refused (``ValueError``) before the body runs. If the body
    raises, the temporary file is removed and ``path`` is untouched.
    """
    if mode not in ("wb", "w"):
        raise ValueError(f"`mode` must be 'wb' or 'w', got {mode!r}")
    path = Path(path)
    if path.is_dir():  # os.replace would fail only after the whole body ran
        raise ValueError(f"{path} is a directory; expected a file path to write")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp creates 0600; give the file the mode open() would
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save_figure(fig, path, dpi: int = 120) -> Path:
    """Save a matplotlib figure to ``path`` atomically (:func:`atomic_open`), the format from its suffix (PNG
    without one), and close it; returns the path."""
    import matplotlib.pyplot as plt

    with atomic_open(path, "wb") as fh:
        fig.savefig(fh, dpi=dpi, format=Path(path).suffix[1:] or "png")
    plt.close(fig)
    return Path(path)


def write_atomic(path, data) -> Path:
    """Write ``data`` (``bytes`` or ``str``) to ``path`` atomically (:func:`atomic_open`); returns the path."""
    if not isinstance(data, (bytes, str)):
        raise TypeError(f"`data` must be bytes or str, got {type(data).__name__}")
    with atomic_open(path, "wb" if isinstance(data, bytes) else "w") as fh:
        fh.write(data)
    return Path(path)


def save_arrays(path, arrays: dict, *, fmt: str, version: int) -> Path:
    """Write ``arrays`` plus ``format``/``version`` tags to ``path`` atomically (temporary file + ``os.replace``)."""
    path = Path(path)
    payload = {"format": np.array(fmt), "version": np.array(int(version))}
    for key, val in arrays.items():
        arr = np.asarray(val)
        if arr.dtype == object:
            raise TypeError(f"array `{key}` has dtype object, which cannot be stored without pickle")
        payload[key] = arr
    with atomic_open(path, "wb") as fh:
        np.savez(fh, **payload)
    return path


def _read_npz(path: Path, expected: str) -> dict:
    """Every array of the ``.npz`` at ``path``, each member's CRC-32 checked; ``ValueError`` naming the file if it
    is a directory, not a zip, or damaged in any way (``FileNotFoundError`` if it does not exist)."""
    if path.is_dir():
        raise ValueError(f"{path} is a directory; expected a {expected} .npz file")
    if not path.is_file():
        raise FileNotFoundError(f"no such file: {path}")
    with open(path, "rb") as fh:
        magic = fh.read(4)
    if magic not in (b"PK\x03\x04", b"PK\x05\x06"):
        raise ValueError(f"{path} is not an .npz file (it does not start with the zip signature 'PK'; "
                         f"first bytes {magic!r}): expected a {expected} file written by gnnmpc-lite")
    try:
        # Check every member's CRC-32 first: numpy stops reading at the size its own header states, so a damaged
        # .npy header (a shape or header length one bit off) would otherwise load shifted or truncated data.
        with zipfile.ZipFile(path) as zf:
            bad = zf.testzip()
        if bad is not None:
            raise ValueError(f"member {bad!r} fails its CRC-32 check")
        with np.load(path, allow_pickle=False) as data:
            arrays = {key: data[key] for key in data.files}
    except Exception as exc:  # noqa: BLE001 -- any failure to parse the bytes is a bad file, whatever zip/numpy raise
        raise ValueError(f"{path} is not a readable .npz file (truncated or corrupted?): "
                         f"{type(exc).__name__}: {exc}") from exc
    return arrays


def load_arrays(path, *, fmt: str, versions: tuple[int, ...]) -> dict:
    """Read a file written by :func:`save_arrays`, checking its format tag and version.

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    ValueError
        If the file is truncated, corrupted, not an ``.npz``, of another format, or of an unknown version.
    """
    path = Path(path)
    arrays = _read_npz(path, fmt)
    tag = arrays.get("format")
    got = str(tag) if tag is not None and tag.shape == () and tag.dtype.kind == "U" else "<none>"
    if got != fmt:
        raise ValueError(f"{path} is not a {fmt!r} file: its format tag is {got!r}")
    version = arrays.get("version")
    if version is None or version.shape != () or version.dtype.kind not in "iu":
        shown = "missing" if version is None else f"{version.dtype} array of shape {version.shape}"
        raise ValueError(f"{path}: `version` must be one integer, got {shown}")
    if int(version) not in versions:
        raise ValueError(f"{path} has {fmt} version {int(version)}; this gnnmpc-lite reads versions {list(versions)}")
    return arrays


def read_scalar(arrays: dict, key: str, path, kinds: str = "f"):
    """Entry ``key`` of a loaded file as a Python scalar, refusing a missing entry, any shape but (), or a dtype
    kind outside ``kinds`` (``"f"`` float, ``"i"``/``"u"`` integer, ``"U"`` string) with a ``ValueError`` naming
    the file. Integer entries are accepted where ``"f"`` is asked for."""
    if key not in arrays:
        raise ValueError(f"{path}: entry `{key}` is missing")
    arr = arrays[key]
    allowed = kinds + ("iu" if "f" in kinds else "")
    if arr.shape != () or arr.dtype.kind not in allowed:
        raise ValueError(f"{path}: entry `{key}` must be a single value of kind {kinds!r}, got {arr.dtype} array of "
                         f"shape {arr.shape}")
    return str(arr) if arr.dtype.kind == "U" else arr.item()


def save_model(path, model: GNNDynamics, report=None, plant=None) -> Path:
    """Save architecture, weights, normalisation, graph, ``dt`` (and node attributes and rest states, when the
    architecture uses them) of ``model`` to one ``.npz`` file.

    Parameters
    ----------
    path : str or Path
        Target file (parent directories are created).
    model : GNNDynamics or InputMemory
        A memory model (:mod:`gnnmpc_lite.gnn.memory`) is stored as its network and the JSON entry ``memory``
        (its rate); :func:`load_model` gives it back.
    report : StabilityReport, optional
        Stored as the JSON entry ``report`` (:func:`load_report` reads it back; :func:`load_model` ignores it).
    plant : PlantStamp, optional
        The plant the model was trained on, stored as the JSON entry ``plant`` (:func:`load_plant_stamp`).

    Returns
    -------
    Path
    """
    memory = None
    if type(model).__name__ == "InputMemory":  # a memory model: its network, and the memory's rate
        memory, model = {"rate": model.rate}, model.inner
    if not isinstance(model, GNNDynamics):
        raise TypeError(f"`model` must be a GNNDynamics or an InputMemory of one, got {type(model).__name__}")
    cfg = model.config
    cfg_dict = {"psi_hidden": cfg.psi_hidden, "msg_dim": cfg.msg_dim, "phi_hidden": cfg.phi_hidden}
    if cfg.attr_dim or cfg.rest_offset:  # written only when used: older readers load today's files unchanged
        cfg_dict.update(attr_dim=cfg.attr_dim, rest_offset=cfg.rest_offset, attr_input=cfg.attr_input)
    arrays = {
        "config": np.array(json.dumps(cfg_dict)),
        "senders": model.graph.senders, "receivers": model.graph.receivers,
        "n_node": np.array(model.graph.n_node), "nu": np.array(model.nu), "dt": np.array(model.dt),
    }
    for name in Normalization.FIELDS:
        arrays[f"norm_{name}"] = getattr(model.norm, name)
    if memory is not None:
        arrays["memory"] = np.array(json.dumps(memory))
    if model.node_attr is not None:
        arrays["node_attr"] = model.node_attr
    if model.node_rest is not None:
        arrays["node_rest"] = model.node_rest
    for net_name, net in (("psi", model.psi), ("phi", model.phi)):
        for layer, (w, b) in enumerate(zip(net.weights, net.biases)):
            arrays[f"{net_name}_W{layer}"] = w
            arrays[f"{net_name}_b{layer}"] = b
    bad = [k for k, v in arrays.items() if np.asarray(v).dtype.kind == "f" and not np.all(np.isfinite(v))]
    if bad:  # load_model would refuse the file: do not overwrite a good one with it
        raise NonFiniteError(f"refusing to save a model with non-finite entries in {', '.join(bad)} (diverged training?)")
    if report is not None:
        if not callable(getattr(report, "to_json", None)):
            raise TypeError(f"`report` must be a StabilityReport, got {type(report).__name__}")
        arrays["report"] = np.array(report.to_json())
    if plant is not None:
        arrays["plant"] = np.array(_stamp(plant).to_json())
    return save_arrays(path, arrays, fmt=MODEL_FORMAT, version=MODEL_VERSION)


def _stamp(plant) -> PlantStamp:
    if not isinstance(plant, PlantStamp):
        raise TypeError(f"`plant` must be a PlantStamp (gnnmpc_lite.fingerprint.plant_fingerprint), got "
                        f"{type(plant).__name__}")
    return plant


def _model_arrays(path) -> tuple[dict, str]:
    """Every array of a model file of any kind and its format tag (ValueError for any other file)."""
    kind = model_kind(path)
    fmt = MODEL_FORMAT if kind == "gnn" else BASELINE_FORMATS[kind]
    return load_arrays(path, fmt=fmt, versions=(MODEL_VERSION,)), fmt


def load_plant_stamp(path) -> PlantStamp | None:
    """The :class:`~gnnmpc_lite.reports.PlantStamp` a model file of any kind records (the plant it was trained on),
    or None if it records none.

    Raises
    ------
    ValueError
        On a file that is not a model file, or a malformed ``plant`` entry.
    """
    a, _ = _model_arrays(path)
    if "plant" not in a:
        return None
    entry = a["plant"]
    try:
        if entry.shape != () or entry.dtype.kind != "U":
            raise ValueError(f"expected one string, got {entry.dtype} array of shape {entry.shape}")
        return PlantStamp.from_json(str(entry))
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{path}: malformed plant entry: {exc}") from exc


def update_model_file(path, *, report=None, plant=None) -> Path:
    """Store a stability report and/or a plant stamp in an existing model file of any kind, atomically; every other
    entry is written back as it was read, so the model predicts bit-identically (only metadata changes).

    Parameters
    ----------
    path : str or Path
        A model file (GNN for ``report``; any kind for ``plant``).
    report : StabilityReport, optional
        Replaces the stored report.
    plant : PlantStamp, optional
        Replaces the stored plant stamp.

    Returns
    -------
    Path

    Raises
    ------
    ValueError
        Not a model file, nothing to store, or a report for a baseline (only a GNN file holds one).
    """
    if report is None and plant is None:
        raise ValueError("nothing to store: give `report` and/or `plant`")
    a, fmt = _model_arrays(path)
    if report is not None:
        if fmt != MODEL_FORMAT:
            raise ValueError(f"{path} is a {fmt} file; only a GNN model file ({MODEL_FORMAT}) holds a stability report")
        if not callable(getattr(report, "to_json", None)):
            raise TypeError(f"`report` must be a StabilityReport, got {type(report).__name__}")
        a["report"] = np.array(report.to_json())
    if plant is not None:
        a["plant"] = np.array(_stamp(plant).to_json())
    version = int(a.pop("version"))
    a.pop("format")
    save_arrays(path, a, fmt=fmt, version=version)
    back, _ = _model_arrays(path)  # validated on the way back: every entry as written, every CRC-32 checked
    if set(back) - {"format", "version"} != set(a) or not all(back[k].tobytes() == a[k].tobytes() for k in a):
        raise ValueError(f"{path} does not read back as written")
    if fmt == MODEL_FORMAT:
        load_model(path)
    return Path(path)


def load_model(path) -> GNNDynamics:
    """Load a model written by :func:`save_model`; the result predicts bit-identically to the saved one (an
    :class:`~gnnmpc_lite.gnn.memory.InputMemory` when the file holds a memory model).

    Raises
    ------
    ValueError
        On a truncated, corrupted or foreign file, an unknown version, or inconsistent contents.
    """
    a = load_arrays(path, fmt=MODEL_FORMAT, versions=(MODEL_VERSION,))
    try:
        cfg_dict = json.loads(read_scalar(a, "config", path, "U"))
        config = GNNConfig(psi_hidden=tuple(cfg_dict["psi_hidden"]), msg_dim=int(cfg_dict["msg_dim"]),
                           phi_hidden=tuple(cfg_dict["phi_hidden"]), attr_dim=cfg_dict.get("attr_dim", 0),
                           rest_offset=cfg_dict.get("rest_offset", False),
                           attr_input=cfg_dict.get("attr_input", False))
        nu, dt = read_scalar(a, "nu", path, "iu"), read_scalar(a, "dt", path)
        n_node = read_scalar(a, "n_node", path, "iu")
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"`dt` must be a finite number > 0, got {dt}")
        graph = Graph(a["senders"], a["receivers"], int(n_node))
        norm = Normalization(*(a[f"norm_{name}"] for name in Normalization.FIELDS))
        nets = {}
        for net_name, hidden in (("psi", config.psi_hidden), ("phi", config.phi_hidden)):
            n_layer = len(hidden) + 1
            nets[net_name] = MLP([a[f"{net_name}_W{i}"] for i in range(n_layer)],
                                 [a[f"{net_name}_b{i}"] for i in range(n_layer)])
        model = GNNDynamics(graph, int(nu), float(dt), nets["psi"], nets["phi"], norm, config,
                            a.get("node_attr"), a.get("node_rest"))
    except (KeyError, TypeError, AttributeError, IndexError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path} is a {MODEL_FORMAT} file with missing or malformed entries: {exc!r}") from exc
    except ValueError as exc:
        if str(exc).startswith(str(path)):
            raise
        raise ValueError(f"{path} holds an inconsistent model: {exc}") from exc
    widths_ok = (model.psi.sizes[1:-1] == list(config.psi_hidden) and model.phi.sizes[1:-1] == list(config.phi_hidden)
                 and model.psi.n_out == config.msg_dim)
    if not widths_ok:
        raise ValueError(f"{path}: stored weights do not match the stored architecture {config}")
    if "memory" in a:  # a memory model (gnnmpc_lite.gnn.memory): the network behind its actuator memory
        from .gnn.memory import InputMemory

        try:
            return InputMemory(model, json.loads(read_scalar(a, "memory", path, "U"))["rate"])
        except (KeyError, TypeError, ValueError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path}: malformed memory entry: {exc!r}") from exc
    return model


def load_report(path):
    """The :class:`~gnnmpc_lite.train.stability.StabilityReport` stored in a model file, or None if it has none.

    Raises
    ------
    ValueError
        On a bad file (as :func:`load_model`) or a malformed report entry.
    """

    a = load_arrays(path, fmt=MODEL_FORMAT, versions=(MODEL_VERSION,))
    if "report" not in a:
        return None
    entry = a["report"]
    try:
        if entry.shape != () or entry.dtype.kind != "U":
            raise ValueError(f"expected one string, got {entry.dtype} array of shape {entry.shape}")
        return StabilityReport.from_json(str(entry))
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{path}: malformed stability report entry: {exc}") from exc


def model_kind(path) -> str:
    """``"gnn"``, ``"mlp"``, ``"koopman"`` or ``"ssm"`` from a model file's format tag (ValueError otherwise)."""
    path = Path(path)
    tag = _read_npz(path, "model").get("format")
    tag = str(tag) if tag is not None and tag.shape == () and tag.dtype.kind == "U" else "<none>"
    kinds = {MODEL_FORMAT: "gnn", **{v: k for k, v in BASELINE_FORMATS.items()}}
    if tag not in kinds:
        raise ValueError(f"{path} is not a model file: its format tag is {tag!r}, expected one of {sorted(kinds)}")
    return kinds[tag]
