r"""Every model kind behind one door: load any model file, move it onto a plant's graph, and build the MPC for
whatever model it holds.

The main job (``gnnmpc-lite track``) and the benchmarks take a model file of any kind — the GNN, or one of
Table I's baselines (MLP, Koopman, SSM) — and need its MPC. The GNN and the MLP predict the plant's node states,
so :func:`~gnnmpc_lite.control.tracking.trunk_controller` serves them as is (and
:func:`~gnnmpc_lite.control.member.member_controller` on a member of the local trunk family); the delay models
(Koopman, SSM) have a state of their own and get their MPC from :mod:`gnnmpc_lite.baselines.adapter`.

A model is trained on one graph; a family GNN (node attributes of :mod:`gnnmpc_lite.sim.local_family`) runs on every
member of its family with the same weights. :func:`on_plant` moves it onto a member's graph, and refuses by name any
model that cannot be moved (a baseline, a GNN of another graph without the family's attributes).
"""

from __future__ import annotations

from .control.member import member_controller
from .control.memory_state import memory_controller
from .control.offset_free import OffsetFree
from .control.options import Hooks, RTIOptions
from .control.tracking import TRUNK_OFFSET_FREE, trunk_controller
from .data import DEFAULT_MODEL
from .gnn.memory import InputMemory
from .io import load_model, model_kind
from .sim.local_family import FAMILY_MODEL, is_family_model, is_member, member_model
from .sim.local_physics import is_physics_model
from .sim.sheet_family import SHEET_MODEL, is_sheet_member, is_sheet_model, sheet_model

__all__ = ["NODE_STATE_KINDS", "PlantMismatchError", "check_plant", "controller_for", "default_model",
           "default_offset_free", "default_options", "load_any", "offset_free_for", "on_plant"]

#: Model kinds whose state is the plant's node states ``(M, 6)``.
NODE_STATE_KINDS = ("gnn", "mlp")


def load_any(path, plant=None):
    """Load a model of any kind (:func:`~gnnmpc_lite.io.model_kind` reads it from the file's format tag): a
    ``GNNDynamics``, ``MLPDynamics``, ``KoopmanModel`` or ``SSMModel``; with ``plant``, moved onto its graph
    (:func:`on_plant`)."""
    kind = model_kind(path)
    if kind == "gnn":
        model = load_model(path)
    else:
        from .baselines.files import load_baseline

        model = load_baseline(path, kind)
    return model if plant is None else on_plant(model, plant, name=str(path))


class PlantMismatchError(ValueError):
    """A model file records another plant than the one it is asked to serve (:func:`check_plant`)."""


def check_plant(path, plant, *, force: bool = False) -> str | None:
    """Check that the model file at ``path`` was trained on ``plant`` (a :class:`~gnnmpc_lite.reports.PlantStamp`,
    e.g. :func:`~gnnmpc_lite.fingerprint.plant_fingerprint` of the CLI's ``--plant``).

    Returns ``None`` when the recorded fingerprint matches, else a warning to show the user: the file records no
    plant (its plant is unknown), or, with ``force``, it records another one.

    Raises
    ------
    PlantMismatchError
        The file records another plant and ``force`` is false; the message names both and the way out.
    """
    from .io import load_plant_stamp

    stored = load_plant_stamp(path)
    if stored is None:
        return (f"WARNING: {path} records no plant fingerprint: the plant it was trained on is unknown, and nothing "
                f"checks that it is {plant.plant} (stamp it: `gnnmpc-lite report {path} --stamp-plant PLANT`)")
    if stored.fingerprint == plant.fingerprint:
        return None
    if plant.wraps is not None and stored.fingerprint == plant.wraps:
        return (f"note: {path} was trained on {stored.plant}, which {plant.plant} wraps: its actuators, sensing and "
                "latency are not in the model")
    what = (f"{path} was trained on {stored.plant} (plant fingerprint {stored.fingerprint}) but the plant is "
            f"{plant.plant} (fingerprint {plant.fingerprint})")
    if not force:
        raise PlantMismatchError(f"{what}: its predictions are of another robot; train a model on this plant "
                                 "(`gnnmpc-lite collect --plant P --out D` and `gnnmpc-lite train --data D --plant P "
                                 "--out M`), or pass --force-plant to use it anyway")
    return f"WARNING: {what}; used anyway (--force-plant): expect its predictions, and the control, to be off"


def default_model(plant=None):
    """The shipped model for ``plant``: the family model ``data/local_trunk_gnn.npz`` for a member of the local
    trunk family (:func:`~gnnmpc_lite.sim.local_family.is_member`), ``data/sheet_gnn.npz`` for a sheet
    (:func:`~gnnmpc_lite.sim.sheet_family.is_sheet_member`), else the trunk's ``data/trunk_gnn.npz``."""
    if plant is not None and is_sheet_member(plant):
        return SHEET_MODEL
    return FAMILY_MODEL if plant is not None and is_member(plant) else DEFAULT_MODEL


def _nodes(model) -> int:
    """The plant nodes a model predicts (a delay model's own graph is one node of its state, not the plant's)."""
    n = getattr(model, "n_node", None)
    return int(n) if n is not None else int(model.graph.n_node)


def on_plant(model, plant, name: str = "the model"):
    """``model`` on ``plant``'s graph: as it is when the node counts agree, else a family GNN moved onto the member
    (:func:`~gnnmpc_lite.sim.local_family.member_model`: the member's chain, node attributes and rest states, the
    same weights; a model that sees the member's physics, ``N_ATTR_PHYS`` attributes, always, with the plant's
    ``family_params``); a sheet GNN always onto the sheet's grid (:func:`~gnnmpc_lite.sim.sheet_family.sheet_model`: its
    attributes and rest states, which depend on both sides, not only on ``M``).

    Raises
    ------
    ValueError
        The node counts differ and the model cannot be moved: a baseline, a GNN without the local family's node
        attributes, or a plant that is not a member of the local trunk family; the message names the model, what it
        is and what the plant has.
    """
    m, M = _nodes(model), int(plant.n_node)
    if is_sheet_member(plant) and getattr(model, "kind", "gnn") == "gnn" and is_sheet_model(model):
        return sheet_model(model, *plant.sheet_shape, plant.family_params)  # its grid, even when M agrees
    if m == M and not (is_physics_model(model) and is_member(plant)):  # a physics model always sees the member's
        return model
    kind = getattr(model, "kind", "gnn")
    what = f"{name} is a {kind} model on M={m} nodes but the plant has M={M}"
    if kind != "gnn":
        raise ValueError(f"{what}: only a family GNN (node attributes of gnnmpc_lite.sim.local_family) moves onto "
                         f"another graph, not a {kind} model; train one on this plant or pass a model with M={M}")
    if not is_family_model(model):
        cfg = model.config
        raise ValueError(f"{what}: it cannot be moved, its node attributes are not the local trunk family's "
                         f"(expected a chain with attr_dim 11, 8 or 18 holding the family's table, got attr_dim="
                         f"{cfg.attr_dim}, rest_offset={cfg.rest_offset}); pass a model with M={M}")
    if not is_member(plant):
        raise ValueError(f"{what}: a family GNN moves only onto a member of the local trunk family (a plant file of "
                         f"generator 'local_trunk'), got a {type(plant).__name__} that is not one")
    return member_model(model, M, getattr(plant, "family_params", None))


def offset_free_for(model) -> OffsetFree:
    """The offset-free settings that suit ``model``'s state: a force per node (``mode="velocity"``) on node states,
    an additive disturbance on the model's own state (``mode="state"``) for the delay models; both with the gain
    of :data:`~gnnmpc_lite.control.tracking.TRUNK_OFFSET_FREE`."""
    if getattr(model, "kind", "gnn") in NODE_STATE_KINDS:
        return TRUNK_OFFSET_FREE
    return OffsetFree(mode="state", gain=TRUNK_OFFSET_FREE.gain)


def default_offset_free(model, plant, options: RTIOptions) -> bool:
    """Whether the default controller of ``model`` on ``plant`` with ``options`` tracks offset-free: for a
    node-state model (GNN, MLP) on the trunk and any plant that is not a member of a family (the local trunk family,
    the sheet), whose member tuning is stated without it (:mod:`gnnmpc_lite.control.member`). A step that reuses its
    prediction (``FAST``) keeps it off too: the fast step's figures are stated without it (with it:
    ``benchmarks/family_physics.py --offset-free``). The delay models (Koopman, SSM) keep
    it off too: with it, Koopman's lifted condenser, which holds a constant prediction, gives way to condensing
    every step through the lifted state (46 ms against 2 ms per step, ``docs/results/baselines.md``)."""
    from .control.options import Reuse

    return not (is_member(plant) or is_sheet_member(plant) or getattr(model, "kind", "gnn") not in NODE_STATE_KINDS
                or isinstance(options.prediction, Reuse))


def default_options(model, plant) -> RTIOptions:
    """The controller options ``controller_for`` and ``gnnmpc-lite track`` use when none are given:
    :func:`~gnnmpc_lite.control.options.options_for` (``EXACT``, or ``FAST`` for a GNN on many nodes), with
    offset-free tracking (:func:`offset_free_for`) where :func:`default_offset_free` says so."""
    from .control.options import options_for

    options = options_for(model)
    if not default_offset_free(model, plant, options):
        return options
    return options.replace(offset_free=offset_free_for(model))


def controller_for(model, plant, reference, *, options: RTIOptions | None = None, hooks: Hooks | None = None,
                   lifted_fast: bool = True, **tuning):
    r"""The trunk MPC for a model of any kind with :data:`~gnnmpc_lite.control.tracking.TRUNK_TUNING` (``tuning``
    overrides ``q_pos``, ``r``, ``rate``, ``horizon``, ``q_terminal``; ``q_vel`` for node-state models); on a member
    of the local trunk family, the member's tuning scaled to the reference's size
    (:func:`~gnnmpc_lite.control.member.member_controller`). ``options``: default :func:`default_options`.

    ``q_pos`` (1/m^2) weighs the end-effector position error for every kind: on the node state (GNN, MLP), on
    :math:`C z` (Koopman) or on the Gauss-Newton output (SSM). ``lifted_fast`` (Koopman only): condense once instead
    of every step (off with offset-free tracking, whose disturbance the constant prediction cannot see).

    A memory model (:class:`~gnnmpc_lite.gnn.memory.InputMemory`) gets
    :func:`~gnnmpc_lite.control.memory_state.memory_controller`: the trunk OCP on the node states, the memory kept
    from the applied inputs.

    Returns
    -------
    SQPRTIController, DelayStateController or MemoryStateController
        Anything :func:`~gnnmpc_lite.control.tracking.run_tracking` drives.
    """
    if options is None:
        options = default_options(model, plant)
    if isinstance(model, InputMemory):  # node states and the actuator memory the controller keeps
        return memory_controller(model, plant, reference, options=options, hooks=hooks, **tuning)
    if getattr(model, "kind", "gnn") in NODE_STATE_KINDS:
        if is_member(plant) or is_sheet_member(plant):
            return member_controller(model, plant, reference, options, hooks=hooks, **tuning)
        return trunk_controller(model, plant, reference, options=options, hooks=hooks, **tuning)
    if hooks is not None:
        raise ValueError(f"hooks are not supported for a {model.kind} model (its state is not the node states)")
    from .baselines.adapter import delay_state_controller

    return delay_state_controller(model, plant, options=options, lifted_fast=lifted_fast, **tuning)
