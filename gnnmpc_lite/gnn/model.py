r"""Message-passing GNN dynamics (interaction network) and its exact linearization.

Forward model (Section III-A of Eberhard et al.), for every node ``i`` with state :math:`x^i = [p^i, v^i]`:

.. math::

    e^{ij} = x^i - x^j, \qquad m^i = \sum_{j \in \mathcal N(i)} \psi(e^{ij}), \qquad
    \Delta v^i = \phi(x^i, m^i, u), \qquad v^{i\prime} = v^i + \Delta v^i, \qquad
    p^{i\prime} = p^i + \Delta t\, v^{i\prime} .

Normalisation lives inside the model: :math:`\psi` sees :math:`(e - \mu_e)/\sigma_e`, :math:`\phi` sees
:math:`((x - \mu_x)/\sigma_x,\ m,\ (u - \mu_u)/\sigma_u)` and predicts :math:`(\Delta v - \mu_{\Delta v})/\sigma_{\Delta v}`.

The linearization (Section III-B, :math:`A^{ii}, A^{ij}, B^i, c^i` of each stage) is computed in reverse mode
by :mod:`gnnmpc_lite.gnn.jacobian`: three cotangent rows (one per component of :math:`\Delta v`) pass back through
:math:`\phi` and, gathered to every incoming edge, through :math:`\psi`.

There are two implementations of the same forward pass, both on the *folded* networks (the normalisation
multiplied into the first and last layers, built once and cached until the parameters change, so they take raw
states and inputs and return raw :math:`\Delta v`). :meth:`GNNDynamics.step` and :meth:`GNNDynamics.rollout` use
the prediction path, :meth:`predictor().dv <gnnmpc_lite.gnn.predict.Predictor.dv>` (:mod:`gnnmpc_lite.gnn.predict`:
the static inputs folded into biases, float32 optional). Training and the linearization use the MLP forward with
kept activations, :meth:`GNNDynamics.forward_pass` (:mod:`gnnmpc_lite.gnn.forward`; :meth:`GNNDynamics.backward`
maps its folded gradients back to the stored parameters). ``tests/gnn/test_gnn_predict.py`` holds the two equal
(to ``1e-12`` relative). In SQP-RTI the nominal rollout's activations are the linearization's forward pass:
:meth:`GNNDynamics.linearize_rollout` runs the rollout through ``forward_pass`` and keeps them, so a control step
makes one forward sweep, not two.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._checks import as_float_array, as_int
from .config import NX, GNNConfig, Normalization
from .fold import Folded, aggregate, build_fold
from .forward import backward, forward_pass, integrate_into, sweep
from .jacobian import frozen_blocks, jacobian_blocks
from .predict import Predictor
from .graph import Graph
from .linear import LinearGraphDynamics
from .mlp import MLP

__all__ = ["GNNConfig", "GNNDynamics", "Normalization"]

_PARAMETERS = ("psi", "phi", "norm", "dt", "graph", "node_attr", "node_rest", "forward_dtype")
_FORWARD_DTYPES = ("float64", "float32")


@dataclass(eq=False)
class GNNDynamics:
    """The GNN dynamics model :math:`x_{k+1} = F(x_k, u_k)` on a fixed graph.

    Parameters
    ----------
    graph : Graph
        ``M`` nodes, edges ``j -> i``.
    nu : int
        Input dimension.
    dt : float
        Time step in seconds (the position update :math:`p' = p + \\Delta t v'`).
    psi, phi : MLP
        Edge network ``6 -> msg_dim`` and node network ``6 + msg_dim + nu -> 3``, on normalised features.
    norm : Normalization
        Feature scalings, folded into the networks for evaluation (see the module docstring).
    config : GNNConfig
        The architecture ``psi`` and ``phi`` were built from.
    node_attr : ndarray, shape (M, attr_dim), optional
        Static node attributes :math:`a^i`, the last ``attr_dim`` inputs of :math:`\\phi` (``config.attr_dim > 0``).
    node_rest : ndarray, shape (M, 6), optional
        Rest states :math:`\\bar x^i`: both networks see the deviations :math:`x^i - \\bar x^i` (``config.rest_offset``).
    forward_dtype : {"float64", "float32"}
        Precision of the predictions :meth:`step` and :meth:`rollout` (:mod:`gnnmpc_lite.gnn.predict`; the
        states stay float64). The linearization and training always run in float64. Not stored in model files.

    Notes
    -----
    The folded networks are cached. Assigning ``psi``, ``phi``, ``norm``, ``dt`` or ``graph`` drops the cache;
    after changing weights *in place* call :meth:`params_changed` (training does).
    """

    graph: Graph
    nu: int
    dt: float
    psi: MLP
    phi: MLP
    norm: Normalization
    config: GNNConfig = field(default_factory=GNNConfig)
    node_attr: np.ndarray | None = None
    node_rest: np.ndarray | None = None
    forward_dtype: str = "float64"

    def __post_init__(self):
        if not isinstance(self.graph, Graph):
            raise TypeError(f"`graph` must be a Graph, got {type(self.graph).__name__}")
        if isinstance(self.dt, bool) or not isinstance(self.dt, (int, float, np.floating)) or not self.dt > 0 \
                or not np.isfinite(self.dt):
            raise ValueError(f"`dt` must be a positive finite float, got {self.dt!r}")
        self.dt, self.nu = float(self.dt), int(self.nu)
        if self.psi.n_in != NX:
            raise ValueError(f"`psi` must take {NX} inputs, got {self.psi.n_in}")
        want = NX + self.psi.n_out + self.nu + self.config.phi_static_width(self.nu)
        if self.phi.n_in != want or self.phi.n_out != 3:
            raise ValueError(f"`phi` must map {want} -> 3, got {self.phi.n_in} -> {self.phi.n_out}")
        self.norm.validate(self.nu)
        if not isinstance(self.forward_dtype, str) or self.forward_dtype not in _FORWARD_DTYPES:
            raise ValueError(f"`forward_dtype` must be one of {_FORWARD_DTYPES}, got {self.forward_dtype!r}")
        self.node_attr, self.node_rest = self.config.check_static(self.node_attr, self.node_rest, self.graph.n_node)

    def on_graph(self, graph: Graph, node_attr=None, node_rest=None) -> "GNNDynamics":
        """The same networks on another graph (another member of a family): a new model sharing the weights.

        Parameters
        ----------
        graph : Graph
        node_attr : array_like, shape (graph.n_node, attr_dim), optional
            Required when ``config.attr_dim > 0``.
        node_rest : array_like, shape (graph.n_node, 6), optional
            Required when ``config.rest_offset``.
        """
        return GNNDynamics(graph, self.nu, self.dt, self.psi, self.phi, self.norm, self.config, node_attr, node_rest,
                           self.forward_dtype)

    def with_forward_dtype(self, dtype: str) -> "GNNDynamics":
        """The same model (sharing the weights) predicting in ``dtype`` (``"float32"`` or ``"float64"``)."""
        return GNNDynamics(self.graph, self.nu, self.dt, self.psi, self.phi, self.norm, self.config, self.node_attr,
                           self.node_rest, dtype)

    def __setattr__(self, name, value):
        if name in _PARAMETERS:
            self.__dict__.pop("_fold", None)
            self.__dict__.pop("_predict", None)
        super().__setattr__(name, value)

    @classmethod
    def init(cls, graph: Graph, nu: int, dt: float, config: GNNConfig | None = None, seed: int = 0, *,
             node_attr=None, node_rest=None) -> "GNNDynamics":
        """A freshly He-initialised model with identity normalisation.

        Parameters
        ----------
        graph : Graph
        nu : int
            Input dimension ``n_u >= 1``.
        dt : float
            Time step in seconds.
        config : GNNConfig, optional
            Architecture; ``GNNConfig()`` by default.
        seed : int
            Seed of the ``numpy.random.Generator`` used for the weights.
        node_attr, node_rest : array_like, optional
            Static node attributes ``(M, attr_dim)`` and rest states ``(M, 6)`` (see :class:`GNNConfig`).
        """
        config = GNNConfig() if config is None else config
        if not isinstance(config, GNNConfig):
            raise TypeError(f"`config` must be a GNNConfig, got {type(config).__name__}")
        nu = as_int(nu, "nu", low=1)
        rng = np.random.default_rng(seed)
        psi = MLP.init((NX, *config.psi_hidden, config.msg_dim), rng)
        phi = MLP.init((NX + config.msg_dim + nu + config.phi_static_width(nu), *config.phi_hidden, 3), rng)
        phi.weights[-1] *= 0.1  # start near the identity dynamics
        return cls(graph, nu, dt, psi, phi, Normalization.identity(nu), config, node_attr, node_rest)

    @property
    def n_node(self) -> int:
        """Number of nodes ``M`` of the model's graph."""
        return self.graph.n_node

    def params_changed(self) -> None:
        """Drop the cached folded networks after an in-place change of weights or normalisation."""
        self.__dict__.pop("_fold", None)
        self.__dict__.pop("_predict", None)

    def predictor(self) -> Predictor:
        """The one-step map for predictions (:mod:`gnnmpc_lite.gnn.predict`), cached like :meth:`folded`."""
        pred = self.__dict__.get("_predict")
        if pred is None:
            pred = self.__dict__["_predict"] = Predictor(self.folded(), self.graph, self.nu, self.config,
                                                         self.node_attr, self.node_rest, self.forward_dtype)
        return pred

    # ------------------------------------------------------------------ the folded networks and the forward pass
    def folded(self) -> Folded:
        """The networks with the normalisation folded in (built once, cached until the parameters change).

        ``psi``: raw edge difference ``e (..., E, 6)`` -> message; ``phi``: raw ``[x, m, u, a]`` -> raw
        :math:`\\Delta v`; ``diff``: ``x (..., M, 6)`` -> ``x_recv - x_send (..., E, 6)``; ``sum``: messages
        ``(..., E, k)`` -> per-node sums ``(..., M, k)``.
        """
        fold = self.__dict__.get("_fold")
        if fold is None:
            fold = self.__dict__["_fold"] = self._build_fold()
        return fold

    def _build_fold(self) -> Folded:
        return build_fold(self.psi, self.phi, self.norm, self.config, self.graph)

    def aggregate(self, msg):
        r"""Sum per-edge rows ``(..., E, k)`` over the incoming edges of each node -> ``(..., M, k)``
        (:func:`gnnmpc_lite.gnn.fold.aggregate` on this model's graph)."""
        return aggregate(self.graph, msg)

    def forward_pass(self, x, u, keep: bool = False, out=None):
        """:meth:`forward` without the input checks (for callers that checked once: training, Jacobians).

        ``x (..., M, 6)``, ``u (..., nu)`` (float arrays) -> ``dv (..., M, 3)`` [, activations if ``keep``];
        ``out = (psi buffers, phi buffers)`` receives the activations. Not the path of :meth:`step` and
        :meth:`rollout` (:func:`gnnmpc_lite.gnn.forward.forward_pass`, module docstring)."""
        return forward_pass(self, x, u, keep, out)

    def forward(self, x, u, *, keep: bool = False):
        r""":math:`\Delta v^i = \phi(x^i, \sum_j \psi(x^i - x^j), u)` in raw units (Section III-A), batched.

        Parameters
        ----------
        x : array_like, shape (..., M, 6)
        u : array_like, shape (..., nu)
        keep : bool
            Also return the activations ``(psi_acts, phi_acts)`` that :meth:`backward` and the Jacobians use.

        Returns
        -------
        dv : ndarray, shape (..., M, 3)
        activations : tuple of lists, only if ``keep``
        """
        x, u = self._check(x, u)
        return self.forward_pass(x, u, keep)

    def integrate(self, x, dv) -> np.ndarray:
        r"""Semi-implicit Euler: :math:`v' = v + \Delta v`, :math:`p' = p + \Delta t\, v'`; ``(..., M, 6)``."""
        v_next = x[..., 3:] + dv
        return np.concatenate([x[..., :3] + self.dt * v_next, v_next], axis=-1)

    def backward(self, activations, d_dv, *, need_x: bool = False):
        r"""Gradient of a loss with :math:`\partial \ell / \partial \Delta v` = ``d_dv`` (..., M, 3), summed over the batch.

        ``activations`` come from ``forward(x, u, keep=True)``. Returns the gradients in the order
        ``psi.params + phi.params`` of the *stored* (unfolded) parameters, and with ``need_x`` also
        :math:`\partial \ell / \partial x` (..., M, 6) through :math:`\Delta v` only
        (:func:`gnnmpc_lite.gnn.forward.backward` gives the chain rule).

        Returns
        -------
        grads : list of ndarray
        d_x : ndarray, shape (..., M, 6), only if ``need_x``
        """
        return backward(self, activations, d_dv, need_x=need_x)

    def _check(self, x, u, batched: bool = True):
        m, nu = self.graph.n_node, self.nu
        x = as_float_array(x, "x", (..., m, NX) if batched else (m, NX))
        u = as_float_array(u, "u", (..., nu) if batched else (nu,))
        if x.shape[:-2] != u.shape[:-1]:
            raise ValueError(f"`x` (..., M, 6) and `u` (..., nu) need equal leading axes, got {x.shape} and {u.shape}")
        return x, u

    def step(self, x, u) -> np.ndarray:
        r"""One step :math:`x_{k+1} = F(x_k, u_k)`, batched over leading axes.

        Parameters
        ----------
        x : array_like, shape (..., M, 6)
        u : array_like, shape (..., nu)

        Returns
        -------
        ndarray, shape (..., M, 6)
        """
        x, u = self._check(x, u)
        return self.integrate(x, self.predictor().dv(x, u))

    def rollout(self, x0, us) -> np.ndarray:
        """Simulate from ``x0 (M, 6)`` under inputs ``us (T, nu)``; returns ``(T+1, M, 6)``, ``[0] = x0``."""
        x0 = as_float_array(x0, "x0", (self.graph.n_node, NX))
        us = as_float_array(us, "us", (None, self.nu))
        xs = np.empty((us.shape[0] + 1,) + x0.shape)
        xs[0] = x0
        dv = self.predictor().dv
        for k in range(us.shape[0]):
            integrate_into(xs[k], dv(xs[k], us[k]), self.dt, xs[k + 1])
        return xs

    # ------------------------------------------------------------------ linearization
    def linearize(self, xs, us) -> LinearGraphDynamics:
        r"""Exact linearization along a nominal trajectory (Section III-B, analytic ReLU Jacobians).

        Parameters
        ----------
        xs : array_like, shape (N, M, 6)
            Nominal states :math:`\hat x_k`, ``k = 0..N-1``.
        us : array_like, shape (N, nu)
            Nominal inputs :math:`\hat u_k`.

        Returns
        -------
        LinearGraphDynamics
            ``A_self (N, M, 6, 6)``, ``A_edge (N, E, 6, 6)``, ``B (N, M, 6, nu)``, ``c (N, M, 6)`` with
            :math:`A^{ii}_k \hat x^i_k + \sum_j A^{ij}_k \hat x^j_k + B^i_k \hat u_k + c^i_k = F^i(\hat x_k, \hat u_k)`.
        """
        xs, us = self._check(xs, us)
        if xs.ndim != 3:
            raise ValueError(f"`xs` must have shape (N, M, 6), got {xs.shape}")
        return jacobian_blocks(self, xs, us)

    def linearize_rollout(self, x0, us, *, offset=None) -> tuple[np.ndarray, LinearGraphDynamics]:
        r"""The nominal rollout and its linearization from one forward sweep (SQP-RTI steps 1-2).

        Equals ``xs = rollout(x0, us)`` (to rounding: the rollout here runs :meth:`forward_pass`, ``rollout`` the
        prediction path) and ``linearize(xs[:-1], us)``, but the activations of the rollout are kept and reused by
        the reverse passes, so the forward pass runs once (:func:`gnnmpc_lite.gnn.forward.sweep`).

        Parameters
        ----------
        x0 : array_like, shape (M, 6)
        us : array_like, shape (N, nu)
        offset : array_like, shape (M, 6), optional
            A constant :math:`d` added to every predicted state, :math:`\hat x_{k+1} = F(\hat x_k, \hat u_k) + d`
            (the offset-free disturbance :math:`D w`, :mod:`gnnmpc_lite.control.offset_free`); the Jacobians are
            :math:`F`'s and the offsets become :math:`c_k + d`.

        Returns
        -------
        xs : ndarray, shape (N+1, M, 6)
        lin : LinearGraphDynamics
        """
        x0 = as_float_array(x0, "x0", (self.graph.n_node, NX))
        us = as_float_array(us, "us", (None, self.nu))
        if us.shape[0] == 0:
            raise ValueError("`us` must hold at least one stage, got shape (0, nu)")
        if offset is not None:
            offset = as_float_array(offset, "offset", (self.graph.n_node, NX))
        xs, stacked = sweep(self, x0, us, offset)  # forward_pass stage by stage, the activations kept
        return xs, jacobian_blocks(self, xs[:-1], us, acts=stacked, x_next=xs[1:])

    def linearize_frozen(self, xs, us) -> LinearGraphDynamics:
        r"""Frozen sensitivities (RTI): Jacobians of stage 0 only, offsets that keep the whole nonlinear nominal.

        :math:`x_{k+1} \approx A x_k + B u_k + c_k` with :math:`A, B = \partial F / \partial (x, u)` at
        :math:`(\hat x_0, \hat u_0)` (one stage of :meth:`linearize`: cost ``1/N``) and
        :math:`c_k = \hat x_{k+1} - A \hat x_k - B \hat u_k`, so the prediction at the nominal inputs is the
        rollout itself (:mod:`gnnmpc_lite.condensing.toeplitz` condenses it).

        Parameters
        ----------
        xs : array_like, shape (N+1, M, 6)
            Nominal rollout (e.g. ``rollout(x0, us)``).
        us : array_like, shape (N, nu)

        Returns
        -------
        LinearGraphDynamics
            Time-invariant form: ``A_self[0] (M, 6, 6)``, ``A_edge[0] (E, 6, 6)``, ``B[0] (M, 6, nu)``,
            ``c (N, M, 6)``.
        """
        xs = as_float_array(xs, "xs", (None, self.graph.n_node, NX))
        us = as_float_array(us, "us", (xs.shape[0] - 1, self.nu))
        if us.shape[0] == 0:
            raise ValueError("`us` must hold at least one stage, got shape (0, nu)")
        return frozen_blocks(self, xs, us)

    def linearize_flops(self, horizon: int) -> int:
        """Flops of :meth:`linearize` for ``horizon`` stages counted from the layer sizes.

        One forward pass of psi per edge and of phi per node, three reverse rows through each (Jacobians).
        """
        per_node = self.phi.flops_forward() * (1 + 3)
        per_edge = self.psi.flops_forward() * (1 + 3)
        return int(horizon * (self.graph.n_node * per_node + self.graph.n_edge * per_edge))

