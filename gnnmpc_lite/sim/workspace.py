r"""Steady-state workspace of a trunk plant: how far constant inputs at the limits move the end effector, on any
trunk-like plant (:func:`measure_reach`) and on a member of the local trunk family (:func:`member_reach`,
:func:`member_rise`)."""

from __future__ import annotations

import numpy as np

from .._checks import as_int
from .local_family import LocalTrunkParams, local_trunk

__all__ = ["REACH_NODES", "measure_reach", "member_reach", "member_rise"]


def measure_reach(sim, n_directions: int = 16, max_time: float = 6.0, tol: float = 1e-5):
    r"""Horizontal steady-state tip displacement for inputs on the limit circle, in ``n_directions`` directions.

    For direction :math:`\phi_j = 2\pi j / J` every segment gets :math:`(a_x, a_y) = u_{\max}(\cos\phi_j,
    \sin\phi_j)` (inside the box; the box corners reach further). From rest, the input is held until the
    trunk is still (``sim.settle``); the result is :math:`r_j = \|p^{tip}_{xy} - p^{tip,rest}_{xy}\|`.
    ``min(r)`` is a radius the end effector can reach in every direction.

    Parameters
    ----------
    sim : MujocoPlant
        A trunk-like plant with ``nu = 2 S`` inputs ordered ``(a_1x, a_1y, ...)`` (``TrunkSim``, the ASL trunk).
        The plant (its state is reset; noise is ignored: noise-free states are read).
    n_directions : int
        ``J >= 1``.

    Returns
    -------
    phi : ndarray, shape (J,)
        Input directions (rad).
    radius : ndarray, shape (J,)
        Reached horizontal displacement (m).
    heading : ndarray, shape (J,)
        Direction of that displacement (rad), ``~ phi`` for a symmetric trunk.
    """
    if isinstance(n_directions, bool) or not isinstance(n_directions, (int, np.integer)) or n_directions < 1:
        raise ValueError(f"`n_directions` must be an int >= 1, got {n_directions!r}")
    phi = 2 * np.pi * np.arange(n_directions) / n_directions
    rest = sim.rest_state()[-1, :3]
    radius, heading = np.empty(n_directions), np.empty(n_directions)
    n_seg = sim.nu // 2
    for j, a in enumerate(phi):
        sim.reset()
        u = np.tile(np.array([np.cos(a), np.sin(a)]), n_seg) * sim.u_max
        sim.settle(u, max_time=max_time, tol=tol)
        d = sim.true_state()[-1, :2] - rest[:2]
        radius[j], heading[j] = np.hypot(*d), np.arctan2(d[1], d[0])
    sim.reset()
    return phi, radius, heading


#: Discs of the member on which :func:`member_reach` and :func:`member_rise` are measured (the physics is local:
#: a larger member's end effector moves as far).
REACH_NODES = 30


def _hold(n_node: int, u, params, seconds: float = 1.0) -> tuple:
    """Horizontal displacement and rise (m) of the end effector of the ``min(n_node, REACH_NODES)``-disc member
    holding the input ``u (6,)`` for ``seconds`` from rest."""
    plant = local_trunk(min(as_int(n_node, "n_node", low=1), REACH_NODES), params)
    x0 = plant.reset()
    x = x0
    for _ in range(int(round(seconds / plant.dt))):
        x = plant.step(u)
    return float(np.linalg.norm(x[-1, :2] - x0[-1, :2])), float(x[-1, 2] - x0[-1, 2])


def member_reach(n_node: int, params: LocalTrunkParams | None = None) -> float:
    """Horizontal end-effector displacement (m) of the member holding every segment's ``x`` input at its bound
    for 1 s (measured on ``min(M, REACH_NODES)`` discs: the physics is local, so larger members reach as far;
    ``params`` default ``LocalTrunkParams()``, a plant's own are its ``family_params``)."""
    p = LocalTrunkParams() if params is None else params
    u = np.zeros(6)
    u[0::2] = p.u_max
    return _hold(n_node, u, p)[0]


def member_rise(n_node: int, radius: float, params: LocalTrunkParams | None = None) -> float:
    r"""Height (m) by which the end effector rises when the last segment's pair alone holds it ``radius`` sideways
    for 1 s (measured on ``min(M, REACH_NODES)`` discs, like :func:`member_reach`): the plane of a circle of that
    radius.

    The tip cannot bend at its rest height: the slanted end pieces pull it up quadratically in the input (41 um at
    a 0.76 mm offset, 5.3 % of that offset; the other segments' pairs raise it more for the same offset), so a
    path at the rest height leaves an error floor of about that size whatever the model. The lateral offset is
    linear in the input to well below 1 %, so the input for ``radius`` is the bound's scaled by ``radius`` over the
    bound's offset. A path whose sideways offset :math:`d` varies (a figure-eight, a step) lies on the surface
    :math:`z = \mathrm{rise}(d) \approx \mathrm{rise}(R) (d / R)^2`."""
    p = LocalTrunkParams() if params is None else params
    u = np.zeros(6)
    u[4] = p.u_max
    offset, _ = _hold(n_node, u, p)
    u[4] = p.u_max * float(radius) / offset
    return _hold(n_node, u, p)[1]
