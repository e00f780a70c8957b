r"""Reference trajectories for tracking: end-effector circle, figure-eight and step, rest pose, node-wise references.

Every reference is a :class:`Reference`: a time-major state array ``x (T, M, 6)`` sampled at ``t_n = n dt``,
with node states :math:`[p, v]` whose velocities are the *analytic* time derivatives of the positions, and a
node weight pattern ``weights (M,)`` that says which nodes the reference is meant for (1 = tracked, 0 = free;
the controller multiplies its position weight by it). The end-effector paths are

.. math::

    \text{circle:}\quad p(t) = c + R\,(\cos \omega t\; e_1 + \sin \omega t\; e_2), \qquad
    \text{figure-eight:}\quad p(t) = c + W \sin \omega t\; e_1 + \tfrac{W}{2} \sin 2\omega t\; e_2, \qquad
    \text{step:}\quad p(t) = c + a\, [t \ge t_s]\, e_1,

with :math:`\omega = 2\pi / T_p`; ``(e_1, e_2)`` is the plane (``"xy"``, ``"xz"`` or ``"yz"``). The eight spans
:math:`[-W, W] \times [-W/2, W/2]` and passes its centre at :math:`t = 0` (the circle starts at
:math:`c + R e_1`).

Base. The robot hangs from a base point :math:`b` (default the origin, where ``TrunkSim``'s base sits) in a
base frame :math:`R` (default the world frame): the plane ``"xy"`` means :math:`(R e_x, R e_y)`. Both may be
given (``base=``, ``orientation=``) or taken from a plant (``plant=``: ``plant.base_position`` and
``plant.base_orientation`` of :class:`~gnnmpc_lite.sim.plant.MujocoPlant`, whose base frame's ``xy`` plane is
normal to the hanging robot), so the references are right for a robot mounted anywhere. Every reference
commutes with rigid motions: moving and turning the rest pose, the base and its frame together moves and
turns the reference the same way.

Reachable surface. An inextensible trunk hanging from its base cannot move its tip sideways at constant height;
by default (``arc=True``) every path is placed on the surface a constant-curvature trunk reaches, and with
``arc=False`` on the plane of ``center`` raised by ``lift`` :math:`k d^2` for a sideways offset :math:`d`
(:mod:`gnnmpc_lite.control.surface`). :func:`from_trajectory` turns a simulated trajectory into a reference instead.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._checks import as_float_array
from .surface import arc_angle, node_scales, place, rest_pose_array

__all__ = ["Reference", "arc_angle", "circle", "figure_eight", "from_trajectory", "node_scales", "rest", "step"]

_PLANES = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}


@dataclass(frozen=True, eq=False)
class Reference:
    r"""A sampled state reference.

    Parameters
    ----------
    x : ndarray, shape (T, M, 6)
        Node states :math:`[p, v]` at ``t_n = n dt``.
    dt : float
        Sampling period (s).
    weights : ndarray, shape (M,)
        Node weight pattern in ``[0, 1]``: 1 for the tracked nodes.
    """

    x: np.ndarray
    dt: float
    weights: np.ndarray

    def __post_init__(self):
        x = as_float_array(self.x, "x").copy()  # private: freezing below must not freeze the caller's array
        if x.ndim != 3 or x.shape[2] != 6 or x.shape[0] < 1:
            raise ValueError(f"`x` must have shape (T, M, 6) with T >= 1, got {x.shape}")
        w = as_float_array(self.weights, "weights", (x.shape[1],)).copy()
        if np.any(w < 0) or not np.any(w > 0):
            raise ValueError(f"`weights` must be >= 0 with at least one positive entry, got {w}")
        if not float(self.dt) > 0:
            raise ValueError(f"`dt` must be positive, got {self.dt}")
        x.setflags(write=False)
        w.setflags(write=False)
        object.__setattr__(self, "x", x)
        object.__setattr__(self, "weights", w)
        object.__setattr__(self, "dt", float(self.dt))

    @property
    def n_steps(self) -> int:
        """Number of samples ``T``."""
        return self.x.shape[0]

    @property
    def n_node(self) -> int:
        """Number of nodes ``M``."""
        return self.x.shape[1]

    @property
    def tracked(self) -> np.ndarray:
        """Indices of the nodes with a positive weight."""
        return np.flatnonzero(self.weights > 0)

    def window(self, n: int, length: int) -> np.ndarray:
        r"""Samples ``n, n+1, ..., n+length-1``, holding the last sample past the end: ``(length, M, 6)``.

        Beyond the end the held sample keeps its position; its velocity is kept too (it is the reference's
        own last velocity), so a periodic reference should be built long enough for the whole run.
        """
        idx = np.minimum(np.arange(n, n + length), self.n_steps - 1)
        return self.x[np.maximum(idx, 0)]

    def hold_start(self, steps: int) -> "Reference":
        """A copy preceded by ``steps`` samples at rest at the first position (zero velocity), for a settle phase."""
        if steps <= 0:
            return self
        first = self.x[0].copy()
        first[:, 3:] = 0.0
        pre = np.broadcast_to(first, (int(steps),) + first.shape)
        return Reference(np.concatenate([pre, self.x]), self.dt, self.weights)


def _time(seconds: float, dt: float) -> np.ndarray:
    if not float(seconds) > 0 or not float(dt) > 0:
        raise ValueError(f"`seconds` and `dt` must be positive, got seconds={seconds}, dt={dt}")
    return np.arange(int(round(seconds / dt)) + 1) * dt


def circle(radius: float, period: float, center=None, plane: str = "xy", *, rest_pose=None, seconds: float,
           dt: float | None = None, full_body: bool = False, arc: bool = True, base=None, orientation=None,
           plant=None, lift: float = 0.0) -> Reference:
    r"""End-effector circle :math:`p(t) = c + R(\cos\omega t\, e_1 + \sin\omega t\, e_2)`, :math:`\omega = 2\pi/T_p`.

    Velocity :math:`v(t) = R\omega(-\sin\omega t\, e_1 + \cos\omega t\, e_2)`.

    Parameters
    ----------
    radius : float
        ``R`` in metres.
    period : float
        ``T_p`` in seconds.
    center : array_like, shape (3,), optional
        ``c``; default the end effector's rest position ``rest_pose[-1, :3]``.
    plane : {"xy", "xz", "yz"}
        The plane ``(e_1, e_2)``.
    rest_pose : array_like, shape (M, 6)
        Rest state (e.g. ``TrunkSim().rest_state()``): the untracked nodes' reference, and node scales;
        default ``plant.rest_state()``.
    seconds : float
        Duration; ``T = round(seconds / dt) + 1`` samples.
    dt : float
        Sampling period; default ``plant.dt``, else 0.01 s.
    full_body : bool
        Also give every other node its place on the bent trunk (see the module docstring) and weight it.
    arc : bool
        Put the path on the reachable surface of a constant-curvature trunk (default): the end effector's
        height follows the arc through the sideways offset (+3.3 mm at 40 mm for the 0.32 m trunk), since an
        inextensible trunk cannot keep its rest height while bending. ``False``: the path as given (raised by
        ``lift``).
    base : array_like, shape (3,), optional
        Base point ``b`` the trunk hangs from (default ``plant.base_position``, else the origin).
    orientation : array_like, shape (3, 3), optional
        Base frame ``R`` (columns: its axes in the world), in which ``plane`` is read (default
        ``plant.base_orientation``, else the identity).
    plant : MujocoPlant, optional
        Source of the defaults of ``rest_pose``, ``dt``, ``base`` and ``orientation``.
    lift : float
        With ``arc=False``: the path lies on the surface that a sideways offset :math:`d` from the rest tip raises
        towards the base by :math:`k d^2` (``lift`` :math:`= k`, 1/m; default 0, the plane of ``center``), the
        reachable surface of a local-family member
        (:func:`~gnnmpc_lite.sim.workspace.member_rise`, :func:`~gnnmpc_lite.control.member.member_lift`).

    Returns
    -------
    Reference
    """
    lift = _check_lift(lift, arc)
    e1, e2, c, t, w, rest_pose, dt, base = _path_setup(radius, period, center, plane, rest_pose, seconds, dt,
                                                       base, orientation, plant)
    p = c + radius * (np.cos(w * t)[:, None] * e1 + np.sin(w * t)[:, None] * e2)
    v = radius * w * (-np.sin(w * t)[:, None] * e1 + np.cos(w * t)[:, None] * e2)
    return _reference(dt, *place(p, v, rest_pose, full_body, arc, base, lift))


def figure_eight(half_width: float, period: float, center=None, plane: str = "xy", *, rest_pose=None,
                 seconds: float, dt: float | None = None, full_body: bool = False, arc: bool = True, base=None,
                 orientation=None, plant=None, lift: float = 0.0) -> Reference:
    r"""End-effector figure-eight :math:`p(t) = c + W\sin\omega t\, e_1 + \tfrac W2 \sin 2\omega t\, e_2`.

    It spans :math:`2W \times W` (x in ``[-W, W]``, y in ``[-W/2, W/2]`` for the ``"xy"`` plane);
    velocity :math:`v(t) = W\omega\cos\omega t\, e_1 + W\omega\cos 2\omega t\, e_2`.

    Parameters
    ----------
    half_width : float
        ``W`` in metres (the CLI's ``--radius-mm`` / 1000).
    period, center, plane, rest_pose, seconds, dt, full_body, arc, base, orientation, plant, lift
        As in :func:`circle`.

    Returns
    -------
    Reference
    """
    lift = _check_lift(lift, arc)
    e1, e2, c, t, w, rest_pose, dt, base = _path_setup(half_width, period, center, plane, rest_pose, seconds, dt,
                                                       base, orientation, plant)
    W = half_width
    p = c + W * np.sin(w * t)[:, None] * e1 + 0.5 * W * np.sin(2 * w * t)[:, None] * e2
    v = W * w * np.cos(w * t)[:, None] * e1 + W * w * np.cos(2 * w * t)[:, None] * e2
    return _reference(dt, *place(p, v, rest_pose, full_body, arc, base, lift))


def step(size: float, at: float, center=None, plane: str = "xy", *, rest_pose=None, seconds: float,
         dt: float | None = None, full_body: bool = False, arc: bool = True, base=None, orientation=None,
         plant=None, lift: float = 0.0) -> Reference:
    r"""End-effector step :math:`p(t) = c` for :math:`t < t_s`, :math:`p(t) = c + a\, e_1` for :math:`t \ge t_s`: the
    end effector holds ``c``, then moves to the point ``a`` away along :math:`e_1` and holds it there.

    The velocity is zero at every sample (the path's derivative away from the jump; the jump itself is what the
    controller is asked to close). With ``arc`` (or ``lift``) the held point lies on the reachable surface, like
    every point of :func:`circle`.

    Parameters
    ----------
    size : float
        ``a`` in metres (the CLI's ``--radius-mm`` / 1000), > 0.
    at : float
        ``t_s`` in seconds, in ``[0, seconds]``: the samples with ``n dt < t_s`` hold ``c``.
    center, plane, rest_pose, seconds, dt, full_body, arc, base, orientation, plant, lift
        As in :func:`circle` (``center``: the start point ``c``, default the rest tip).

    Returns
    -------
    Reference
    """
    lift = _check_lift(lift, arc)
    if not (np.isfinite(at) and 0 <= at <= seconds):
        raise ValueError(f"`at` must be a time in [0, seconds] = [0, {seconds}] s, got {at}")
    e1, _, c, t, _, rest_pose, dt, base = _path_setup(size, 1.0, center, plane, rest_pose, seconds, dt, base,
                                                      orientation, plant)
    p = c + float(size) * (t >= at - 1e-9 * dt)[:, None] * e1
    return _reference(dt, *place(p, np.zeros_like(p), rest_pose, full_body, arc, base, lift))


def _check_lift(lift, arc: bool) -> float:
    if not (np.isfinite(lift) and lift >= 0):
        raise ValueError(f"`lift` must be a finite number >= 0 (1/m), got {lift}")
    if lift and arc:
        raise ValueError(f"`lift` ({lift}) is the surface of a path without `arc`; pass arc=False with it")
    return float(lift)


def _reference(dt, x, weights) -> Reference:
    return Reference(x, dt, weights)


def _anchor(rest_pose, dt, base, orientation, plant):
    """Fill ``rest_pose, dt, base, orientation`` from ``plant`` where not given; check them."""
    if plant is not None:
        rest_pose = plant.rest_state() if rest_pose is None else rest_pose
        dt = plant.dt if dt is None else dt
        base = getattr(plant, "base_position", None) if base is None else base
        orientation = getattr(plant, "base_orientation", None) if orientation is None else orientation
    if rest_pose is None:
        raise TypeError("`rest_pose` (M, 6) must be given, or a `plant` to take it from")
    x0 = rest_pose_array(rest_pose)
    dt = 0.01 if dt is None else dt
    b = None if base is None else as_float_array(base, "base", (3,))
    R = np.eye(3) if orientation is None else as_float_array(orientation, "orientation", (3, 3))
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ValueError(f"`orientation` must be a rotation matrix (R^T R = I, det R = +1), got {R.tolist()}")
    return x0, dt, b, R


def _path_setup(size, period, center, plane, rest_pose, seconds, dt, base, orientation, plant):
    if plane not in _PLANES:
        raise ValueError(f"`plane` must be one of {sorted(_PLANES)}, got {plane!r}")
    if not float(size) > 0 or not float(period) > 0:
        raise ValueError(f"size and `period` must be positive, got {size} and {period}")
    x0, dt, b, R = _anchor(rest_pose, dt, base, orientation, plant)
    c = x0[-1, :3] if center is None else as_float_array(center, "center", (3,))
    a, bb = _PLANES[plane]
    e1, e2 = R[:, a], R[:, bb]
    return e1, e2, c, _time(seconds, dt), 2 * np.pi / float(period), x0, dt, b


def rest(rest_pose=None, *, seconds: float, dt: float | None = None, full_body: bool = False, base=None,
         plant=None) -> Reference:
    r"""Hold the rest pose: :math:`x_n = x^{\text{rest}}` with zero velocity for ``round(seconds/dt)+1`` samples.

    Parameters
    ----------
    rest_pose : array_like, shape (M, 6)
        Default ``plant.rest_state()``.
    seconds, dt : float
        ``dt`` defaults to ``plant.dt``, else 0.01 s.
    full_body : bool
        Weight every node (else only the end effector).
    base, plant
        As in :func:`circle`.

    Returns
    -------
    Reference
    """
    x0, dt, b, _ = _anchor(rest_pose, dt, base, None, plant)
    p = np.broadcast_to(x0[-1, :3], (_time(seconds, dt).size, 3))
    return _reference(dt, *place(p, np.zeros_like(p), x0, full_body, True, b))


def from_trajectory(xs, dt: float, weights=None) -> Reference:
    r"""A node-wise reference from a recorded or simulated trajectory (e.g. open-loop ``TrunkSim`` under a
    known input), so that every node has a reachable target.

    Parameters
    ----------
    xs : array_like, shape (T, M, 6)
        Recorded states; velocities are taken as recorded.
    dt : float
    weights : array_like, shape (M,), optional
        Node weight pattern; default all nodes.

    Returns
    -------
    Reference
    """
    xs = as_float_array(xs, "xs")
    if xs.ndim != 3 or xs.shape[2] != 6:
        raise ValueError(f"`xs` must have shape (T, M, 6), got {xs.shape}")
    if weights is None:
        weights = np.ones(xs.shape[1])
    return Reference(xs.copy(), dt, weights)
