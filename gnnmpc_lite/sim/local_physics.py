r"""Members of the local trunk family with other physics: randomised draws, and the physics as node attributes.

A real trunk's stiffness is known to 20 % at best and drifts with wear and temperature; a payload changes the tip
mass. A family model meant to cover that trains on members whose :class:`~gnnmpc_lite.sim.local_family.LocalTrunkParams`
are drawn from ranges around the nominal ones:

.. math::

    \theta_j = f_j \, \theta_j^\mathrm{nominal}, \qquad
    f_j \sim \mathcal{U}(a_j, b_j) \;\; \text{(or log-uniform, for the tip mass)},

independently per parameter, with the factor ranges :data:`RANGES` (stiffness of the spine and the shear springs
:math:`\pm 50\,\%`, the foundation's :math:`\pm 30\,\%`, disc mass and every damping :math:`\pm 30\,\%`, tip mass
0.5-5x the disc mass, log-uniform so that a light tip is drawn as often as a heavy one). Everything else (geometry,
pretension, bounds, time step) stays nominal: the inputs, the graph and the rest pose are those of the nominal
member, so a model's interface does not change.

Two ways a model can meet such members:

* **hidden**: the node attributes stay the family's table (:func:`~gnnmpc_lite.sim.local_family.node_attributes`),
  and the model must cover the range from the states alone. A one-step map of :math:`[p, v]` cannot tell a stiff
  member from a soft one, so it predicts their average, and is wrong on both ends and on the nominal member.
* **known** (:func:`~gnnmpc_lite.sim.local_family.physics_attributes`): every node also sees the log-ratios of
  its member's parameters to the nominal ones (:data:`~gnnmpc_lite.sim.local_family.PHYSICS_FIELDS`; its own
  mass, the tip's factor included), zero on the nominal member. A model of the family's table widened with zero
  weights on them (:func:`with_physics_attributes`) is the same function on the nominal member, so fine-tuning
  starts from the shipped model. The user states the member's
  parameters (``family_params`` of a plant from :func:`~gnnmpc_lite.sim.local_family.local_trunk`), as they state
  its size.

The 10 ms step resolves every mode of the nominal member, not of every combination of the ranges: a light disc
(``disc_mass`` 0.7x and a tip of 0.5x) on a stiff, strongly damped spine makes MuJoCo's explicit tendon forces
unstable, and the simulated member blows up from a micrometre. Such a draw is not a trunk, so it is redrawn
(:func:`resolved`: the free response of a 12-disc member from a small offset must not grow).

A draw is a function of its seed only (``numpy.random.default_rng(seed)``, parameters drawn in the sorted order of
their names), so a training set built from seeds is reproducible on any machine.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import replace

import numpy as np

from .local_family import N_ATTR, N_ATTR_PHYS, PHYSICS_FIELDS, LocalTrunkParams, is_family_model, physics_attributes

__all__ = ["LOG_UNIFORM", "MAX_REDRAWS", "RANGES", "is_physics_model", "randomized_params", "resolved",
           "with_physics_attributes"]

#: Factor ranges ``(low, high)`` on the nominal value of each randomised ``LocalTrunkParams`` field.
RANGES = {
    "backbone_stiffness": (0.5, 1.5),
    "shear_stiffness": (0.5, 1.5),
    "foundation_stiffness": (0.7, 1.3),
    "disc_mass": (0.7, 1.3),
    "backbone_damping": (0.7, 1.3),
    "shear_damping": (0.7, 1.3),
    "foundation_damping": (0.7, 1.3),
    "tip_mass_factor": (0.5, 5.0),
}
#: Fields whose factor is drawn log-uniformly (the others uniformly).
LOG_UNIFORM = ("tip_mass_factor",)

_RANDOMIZABLE = ("backbone_stiffness", "shear_stiffness", "foundation_stiffness", "disc_mass", "backbone_damping",
                 "shear_damping", "foundation_damping", "tip_mass_factor")


def _check_ranges(ranges) -> dict:
    if not isinstance(ranges, dict):
        raise TypeError(f"`ranges` must be a dict of field -> (low, high), got {type(ranges).__name__}")
    out = {}
    for name, bounds in ranges.items():
        if name not in _RANDOMIZABLE:
            raise ValueError(f"`ranges` may hold {', '.join(_RANDOMIZABLE)}; got {name!r}")
        try:
            lo, hi = bounds
        except (TypeError, ValueError):
            raise ValueError(f"`ranges[{name!r}]` must be a pair (low, high), got {bounds!r}") from None
        for v in (lo, hi):
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"`ranges[{name!r}]` must hold finite factors > 0, got {bounds!r}")
        if lo > hi:
            raise ValueError(f"`ranges[{name!r}]` must have low <= high, got {bounds!r}")
        out[name] = (float(lo), float(hi))
    return out


def randomized_params(seed, ranges: dict | None = None, base: LocalTrunkParams | None = None) -> LocalTrunkParams:
    r"""One member's parameters drawn from ``ranges`` around ``base`` (module docstring).

    Parameters
    ----------
    seed : int or sequence of int
        Seed of ``numpy.random.default_rng``: the draw is a function of it alone.
    ranges : dict, optional
        ``field -> (low, high)`` factor on the ``base`` value; default :data:`RANGES`. Fields not named keep the
        ``base`` value.
    base : LocalTrunkParams, optional
        Default ``LocalTrunkParams()``.

    Returns
    -------
    LocalTrunkParams

    Examples
    --------
    >>> p = randomized_params(3)
    >>> 0.5 <= p.backbone_stiffness / 1000.0 <= 1.5
    True
    >>> randomized_params(3) == p
    True
    """
    r = _check_ranges(RANGES if ranges is None else ranges)
    b = LocalTrunkParams() if base is None else base
    if not isinstance(b, LocalTrunkParams):
        raise TypeError(f"`base` must be a LocalTrunkParams, got {type(b).__name__}")
    try:
        rng = np.random.default_rng(seed)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"`seed` must be an int >= 0 or a sequence of them, got {seed!r}") from exc
    for _ in range(MAX_REDRAWS):
        change = {}
        for name in sorted(r):
            lo, hi = r[name]
            f = math.exp(rng.uniform(math.log(lo), math.log(hi))) if name in LOG_UNIFORM else rng.uniform(lo, hi)
            change[name] = getattr(b, name) * float(f)
        p = replace(b, **change)
        if resolved(p):
            return p
    raise ValueError(f"no draw of {MAX_REDRAWS} from `ranges` is resolved by the {b.timestep} s step (resolved)")


#: Draws tried before :func:`randomized_params` gives up.
MAX_REDRAWS = 50


def resolved(params: LocalTrunkParams, n_node: int = 12, offset: float = 1e-5, seconds: float = 1.0) -> bool:
    """Whether MuJoCo's step resolves the member of ``params``: the ``n_node``-disc member, started from rest moved by
    i.i.d. N(0, ``offset``^2) per disc coordinate (seed 0), with zero input, stays within 10x its largest initial
    offset for ``seconds`` (a stable member decays; one whose step is too long for its stiffness, damping and
    lightest mass grows exponentially)."""
    from .local_family import local_trunk, rest_states

    plant = local_trunk(n_node, params)
    rest = rest_states(n_node, params)[:, :3]
    x = plant.reset(seed=0, perturbation=offset * math.sqrt(3 * n_node))  # MujocoPlant: sigma / sqrt(n_joint)
    limit = 10 * np.abs(x[:, :3] - rest).max()
    for _ in range(int(round(seconds / plant.dt))):
        x = plant.step(np.zeros(plant.nu))
        if not np.all(np.isfinite(x)) or np.abs(x[:, :3] - rest).max() > limit:
            return False
    return True


def is_physics_model(model) -> bool:
    """Whether ``model`` is a family GNN that sees the member's physics (``N_ATTR_PHYS`` node attributes)."""
    cfg = getattr(model, "config", None)
    return cfg is not None and cfg.attr_dim == N_ATTR_PHYS and is_family_model(model)


def with_physics_attributes(model):
    r"""A family GNN of the table's ``N_ATTR`` attributes widened to ``N_ATTR_PHYS`` (module docstring): the same
    weights, and zero weights from the physics attributes (and their products with the input, with
    ``attr_input``) into :math:`\phi`'s first layer, so it predicts exactly as ``model`` on a nominal member.

    Parameters
    ----------
    model : GNNDynamics
        A family model with ``config.attr_dim == N_ATTR`` (:func:`~gnnmpc_lite.sim.local_family.is_family_model`).

    Returns
    -------
    GNNDynamics
        On the same chain, with the nominal member's physics attributes.
    """
    from dataclasses import replace as dc_replace

    from ..gnn import GNNDynamics
    from ..gnn.config import NX
    from ..gnn.mlp import MLP

    if not (is_family_model(model) and model.config.attr_dim == N_ATTR):
        got = getattr(getattr(model, "config", None), "attr_dim", None)
        raise ValueError(f"`model` must be a family GNN with the table's N_ATTR = {N_ATTR} node attributes, got "
                         f"attr_dim={got}")
    cfg, nu, k = model.config, model.nu, model.psi.n_out
    extra = N_ATTR_PHYS - N_ATTR
    W = model.phi.weights[0]
    head = NX + k + nu + N_ATTR  # rows [x, m, u, a_table]; then the new attributes; then a_table u; then new u
    parts = [W[:head], np.zeros((extra, W.shape[1]))]
    if cfg.attr_input:
        parts += [W[head:head + N_ATTR * nu], np.zeros((extra * nu, W.shape[1]))]
    phi = MLP([np.vstack(parts)] + [w.copy() for w in model.phi.weights[1:]], [b.copy() for b in model.phi.biases])
    new_cfg = dc_replace(cfg, attr_dim=N_ATTR_PHYS)
    m = int(model.graph.n_node)
    attrs = np.hstack([model.node_attr, physics_attributes(m)])
    return GNNDynamics(model.graph, nu, model.dt, model.psi, phi, model.norm, new_cfg, attrs, model.node_rest)
