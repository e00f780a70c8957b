r"""The MPC of a memory model (:class:`~gnnmpc_lite.gnn.memory.InputMemory`): the node states and the actuator
memory the controller keeps from the inputs it applies.

The plant reports :math:`x^i = [p^i, v^i]`; the model's state is :math:`\tilde x^i = [p^i, v^i, z]`, where
:math:`z_{t+1} = (1 - \alpha) z_t + \alpha u_t` filters the inputs the controller sent (from the rest input, zero, at a
run's start). :class:`MemoryStateController` appends :math:`z` to every measurement, pads the reference and the
OCP's weights with zeros on the memory (it is not tracked) and runs the trunk's
:class:`~gnnmpc_lite.control.controller.SQPRTIController` on the augmented state: the same OCP as the memoryless
model's (:func:`~gnnmpc_lite.control.trunk_mpc.trunk_ocp`), Theorem 1's condensing at :math:`n_x = 6 + n_u`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..ocp import OCP
from ..protocols import NX
from .encoded import EncodedStateController
from .options import RTIOptions
from .trunk_mpc import TRUNK_OPTIONS, trunk_ocp, warm_solver

__all__ = ["MemoryStateController", "memory_controller", "memory_ocp"]


def memory_ocp(ocp: OCP, nu: int) -> OCP:
    """``ocp`` on node states extended by ``nu`` memory entries: the weights and the reference padded with zeros
    (the memory is not tracked). An OCP with node constraints or cost rows on the node states is refused: they are
    stated for width 6."""
    if ocp.nx != NX:
        raise ValueError(f"`ocp` must be stated on the node states (nx = {NX}), got nx = {ocp.nx}")
    if ocp.state_constraints or ocp.node_rows is not None or ocp.cost_terms is not None:
        raise ValueError("a memory model's OCP takes the tracking weights only, not node constraints or cost rows "
                         "(obstacle avoidance runs on the memoryless models)")
    nx = NX + int(nu)
    Q = np.zeros(ocp.Q.shape[:2] + (nx, nx))
    Q[..., :NX, :NX] = ocp.Q
    x_ref = np.zeros(ocp.Q.shape[:2] + (nx,))
    x_ref[..., :NX] = ocp.x_ref
    return dataclasses.replace(ocp, Q=Q, x_ref=x_ref)


class MemoryStateController(EncodedStateController):
    """A memory model's MPC on the plant's measurements (module docstring).

    Parameters
    ----------
    model : InputMemory
    inner : SQPRTIController
        On the model's augmented state (:func:`memory_ocp`).
    """

    state_name = "memory state"

    def __init__(self, model, inner):
        super().__init__(inner)
        self.model = model
        self.z = np.zeros(model.nu)

    def forget(self) -> None:
        """Back to the rest input's memory (zero)."""
        self.z = np.zeros(self.model.nu)

    def encode(self, x) -> np.ndarray:
        """``x (M, 6)`` with the memory on every node: ``(M, 6 + nu)``."""
        return self.model.augment(x, self.z)

    def applied(self, x, u) -> None:
        r""":math:`z \leftarrow (1 - \alpha) z + \alpha u` for the input ``u`` just sent (the model's filter)."""
        self.z = (1.0 - self.model.rate) * self.z + self.model.rate * np.asarray(u, dtype=float)

    def set_reference(self, reference) -> None:
        """Track ``reference`` (``Reference`` or ``(T, M, 6)``), padded with zeros on the memory."""
        x = np.asarray(getattr(reference, "x", reference), dtype=float)
        if x.ndim != 3 or x.shape[1:] != (self.model.n_node, NX):
            raise ValueError(f"`reference` must have shape (T, M, 6) with M={self.model.n_node}, got {x.shape}")
        self.inner.set_reference(self.model.augment(x, np.zeros(x.shape[:1] + (self.model.nu,))))

    def plan_states(self, x0=None):
        """The plan's predicted node states ``(N+1, M, 6)`` (the memory dropped), ``None`` without a plan."""
        pred = self.inner.plan_states(None if x0 is None else self.encode(np.asarray(x0, dtype=float)))
        return None if pred is None else pred[..., :NX]


def memory_controller(model, plant, reference, *, options: RTIOptions = TRUNK_OPTIONS, hooks=None, solver=None,
                      **tuning) -> MemoryStateController:
    r"""The trunk MPC (:func:`~gnnmpc_lite.control.trunk_mpc.trunk_ocp`'s weights, ``tuning`` replacing entries) of a
    memory model on the plant's measurements; :func:`gnnmpc_lite.registry.controller_for` is the door for every
    model kind.

    Parameters
    ----------
    model : InputMemory
    plant : object
        ``nu``, ``u_min``, ``u_max``.
    reference : Reference
        For the node weight pattern.
    options : RTIOptions
        As for the memoryless model; offset-free tracking (mode ``"velocity"``) estimates a force per node and leaves
        the memory alone.
    """
    from .controller import SQPRTIController

    if hooks is not None:
        raise ValueError("hooks are not supported for a memory model (its OCP takes the tracking weights only)")
    ocp = memory_ocp(trunk_ocp(plant, reference, **tuning), model.nu)
    inner = SQPRTIController(model, ocp, solver=warm_solver(options) if solver is None else solver, options=options)
    return MemoryStateController(model, inner)
