r"""The controller's options as one object: :class:`RTIOptions`, its prediction part and the two named presets.

Every choice of :class:`~gnnmpc_lite.control.controller.SQPRTIController` that is not a part passed in (model,
OCP, condenser, QP solver, hooks) lives here, as acados keeps its solver choices on ``ocp.solver_options``. The
options validate their own cross-rules on construction, so a controller never sees an impossible combination.

The levers of the fast step, each measured against the exact step in ``docs/results/realtime.md``:

======================  =========================================================================================
``phases="split"``      RTI's preparation / feedback phases (acados' ``rti_phase`` 1 / 2): after the input is sent,
                        the nominal, the linearization and everything of the next QP that does not need
                        :math:`x(t+1)` are prepared; the feedback only completes the affine terms and solves
``sensitivities``       ``"frozen"``: one stage of Jacobians at :math:`(x(t), \hat u_0)`, Toeplitz condensing
``prediction=Reuse()``  rollout reuse: the last nominal shifted by one stage (:mod:`~gnnmpc_lite.control.nominal`)
``qp_backend="daqp"``   a dense dual active-set QP solver, warm-started with the last active set
``precision="float32"`` the prediction's forward passes in single precision (the linearization stays float64)
======================  =========================================================================================

:data:`EXACT` is the plain Algorithm 1 (every stage linearized at a fresh rollout, OSQP, float64). :data:`FAST`
turns every lever on; on the 4-node trunk and the 100-disc family member its closed-loop error stays within 1 % of
the frozen-sensitivity step's.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .._checks import as_float_array, as_int
from .offset_free import OffsetFree
from .steplog import DEFAULT_CAPACITY

__all__ = ["AUTO_FAST_NODES", "EXACT", "FAST", "Fresh", "Hooks", "RTIOptions", "Reuse", "options_for"]

PHASES = ("single", "split")
SENSITIVITIES = ("full", "frozen")
QP_BACKENDS = ("osqp", "daqp")
PRECISIONS = ("float64", "float32")


@dataclass(frozen=True)
class Fresh:
    r"""Step 1 of Algorithm 1 as written: the shifted plan rolled out afresh from :math:`x(t)` at every step."""


@dataclass(frozen=True)
class Reuse:
    r"""Rollout reuse (:mod:`~gnnmpc_lite.control.nominal`): the last nominal shifted by one stage, one model step
    for its new last stage, instead of ``N`` steps.

    Parameters
    ----------
    every : int
        A fresh rollout at least every ``every`` steps (>= 2; the stale stages are then at most ``every - 1``
        steps old).
    tol : float
        The safeguard: a fresh rollout whenever the state the nominal should start from deviates from the reused
        nominal's first stage by more than ``tol`` metres in any node's position.
    keep_sensitivities : bool
        Also keep the linearization for a reused nominal. Frozen: :math:`A, B` of the last fresh nominal, the
        offsets shifted by a stage; full: the stages shifted by one and only the new last stage linearized (exact
        along the reused nominal). Required with full sensitivities (re-linearizing every stage would run a
        forward pass at every stage anyway).
    spread : bool
        Frozen sensitivities with kept sensitivities: spread a refresh over four periods instead of one, so that
        no period carries all of it (:class:`~gnnmpc_lite.control.nominal.NominalSource`): half the fresh rollout
        (the last nominal still shifted), the rest of it (the new nominal: that rollout reused once) with the kept
        :math:`A, B` and new offsets, the next period's Jacobians held back, and the period after them the
        condensing for the new :math:`A, B`. The nominal is then one period older when it is adopted, the
        sensitivities two. A refresh forced by the deviation safeguard is not split. Default True; ``False`` does
        the whole refresh in one period.
    """

    every: int = 20
    tol: float = 1e-3
    keep_sensitivities: bool = True
    spread: bool = True

    def __post_init__(self):
        every = as_int(self.every, "Reuse.every", low=2)
        tol = self.tol
        if isinstance(tol, bool) or not isinstance(tol, (int, float, np.floating)) or not np.isfinite(tol) \
                or not tol >= 0:
            raise ValueError(f"`Reuse.tol` must be a finite number of metres >= 0, got {tol!r}")
        for name in ("keep_sensitivities", "spread"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise TypeError(f"`Reuse.{name}` must be a bool, got {type(getattr(self, name)).__name__}")
        object.__setattr__(self, "spread", bool(self.spread))
        object.__setattr__(self, "every", every)
        object.__setattr__(self, "tol", float(tol))
        object.__setattr__(self, "keep_sensitivities", bool(self.keep_sensitivities))


@dataclass(frozen=True)
class Hooks:
    r"""Nominal-dependent terms of each step's QP, both called as ``fn(x_hat (N+1, M, nx), step)`` with ``step`` the
    controller's step counter (the index into the reference; time ``step * dt``).

    Parameters
    ----------
    constraint_fn : callable, optional
        Returns :class:`~gnnmpc_lite.terms.NodeRows` or ``None`` (e.g. linearized obstacle half-spaces, the same
        number of rows every step).
    cost_fn : callable, optional
        Returns :class:`~gnnmpc_lite.terms.CostTerms` or ``None`` (e.g. barrier or output-tracking costs expanded
        at the nominal).
    """

    constraint_fn: object = None
    cost_fn: object = None

    def __post_init__(self):
        for name in ("constraint_fn", "cost_fn"):
            fn = getattr(self, name)
            if fn is not None and not callable(fn):
                raise TypeError(f"`{name}` must be callable or None, got {type(fn).__name__}")


@dataclass(frozen=True)
class RTIOptions:
    r"""Every option of one SQP real-time iteration per control step (module docstring).

    Parameters
    ----------
    phases : {"single", "split"}
        ``"single"``: the whole iteration runs after the measurement. ``"split"``: RTI's preparation / feedback
        phases; the preparation predicts the next measurement :math:`\hat x(t+1) = f(x(t), u(t))` and
        linearizes there (the standard RTI initial-value embedding), so the plans differ slightly from
        ``"single"``. The first step, and any step after a failed or skipped preparation, runs single-phase.
    sensitivities : {"full", "frozen"}
        ``"full"``: every stage of the nominal linearized. ``"frozen"``: one stage of Jacobians, at
        :math:`(x(t), \hat u_0)`, with the offsets :math:`c_k = \hat x_{k+1} - A \hat x_k - B \hat u_k` of the
        nonlinear rollout (the prediction at the nominal is unchanged), condensed by the Toeplitz path.
    prediction : Fresh or Reuse
        Where the nominal comes from: a fresh rollout every step, or rollout reuse.
    qp_backend : {"osqp", "daqp"}
        Backend of the default QP solver (used when the controller is given no ``solver``).
    precision : {"float64", "float32"}
        Precision of the prediction's forward passes (``model.with_forward_dtype``); Jacobians stay float64.
    offset_free : OffsetFree, optional
        Offset-free tracking (:mod:`~gnnmpc_lite.control.offset_free`): a disturbance estimate in the prediction.
        With :class:`Reuse` the estimate enters the offsets of the reused nominal, never the nominal itself.
    filter_time_constant : float, optional
        :math:`T_f` (s) of the input low-pass :func:`~gnnmpc_lite.control.signals.low_pass` (``None``: off).
    reference_shift : int
        ``s`` in steps: the OCP at step ``t`` tracks ``reference[t + s + k]``.
    max_failures : int
        Consecutive failures after which the nominal is reset to :math:`(x(t), 0)`.
    history : int
        Steps whose status and timings are kept.
    """

    phases: str = "single"
    sensitivities: str = "full"
    prediction: Fresh | Reuse = Fresh()
    qp_backend: str = "osqp"
    precision: str = "float64"
    offset_free: OffsetFree | None = None
    filter_time_constant: float | None = None
    reference_shift: int = 0
    max_failures: int = 3
    history: int = DEFAULT_CAPACITY

    def __post_init__(self):
        for name, allowed in (("phases", PHASES), ("sensitivities", SENSITIVITIES), ("qp_backend", QP_BACKENDS),
                              ("precision", PRECISIONS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"`{name}` must be one of {', '.join(map(repr, allowed))}, "
                                 f"got {getattr(self, name)!r}")
        if not isinstance(self.prediction, (Fresh, Reuse)):
            raise TypeError(f"`prediction` must be Fresh() or Reuse(...), got {type(self.prediction).__name__}")
        if self.offset_free is not None and not isinstance(self.offset_free, OffsetFree):
            raise TypeError(f"`offset_free` must be None or an OffsetFree, got {type(self.offset_free).__name__}")
        if self.reuses and self.sensitivities == "full" and not self.prediction.keep_sensitivities:
            raise ValueError("`Reuse(keep_sensitivities=False)` with sensitivities='full' is refused: re-linearizing "
                             "every stage runs a forward pass at every stage anyway; keep the sensitivities")
        if self.filter_time_constant is not None:
            tf = float(as_float_array(self.filter_time_constant, "filter_time_constant", ()))
            if tf < 0:
                raise ValueError(f"`filter_time_constant` must be >= 0 or None, got {self.filter_time_constant!r}")
            object.__setattr__(self, "filter_time_constant", tf)
        object.__setattr__(self, "reference_shift", as_int(self.reference_shift, "reference_shift", low=0))
        object.__setattr__(self, "max_failures", as_int(self.max_failures, "max_failures", low=1))
        object.__setattr__(self, "history", as_int(self.history, "history", low=1))

    @property
    def reuses(self) -> bool:
        """Whether the nominal may be reused (``prediction`` is a :class:`Reuse`)."""
        return isinstance(self.prediction, Reuse)

    def replace(self, **changes) -> RTIOptions:
        """A copy with ``changes`` (validated again); unknown names are refused."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise TypeError(f"RTIOptions has no option(s) {', '.join(sorted(unknown))}; "
                            f"the options are {', '.join(f.name for f in dataclasses.fields(self))}")
        return dataclasses.replace(self, **changes)


#: Algorithm 1 as written: every stage linearized at a fresh rollout, one phase, OSQP, float64.
EXACT = RTIOptions()
#: Every lever of the fast step: split phases, frozen sensitivities, rollout reuse with kept sensitivities, DAQP,
#: float32 forward passes.
FAST = RTIOptions(phases="split", sensitivities="frozen", prediction=Reuse(), qp_backend="daqp", precision="float32")

#: Graph size from which :func:`options_for` picks :data:`FAST`: the members of the local trunk family from 30
#: discs up, where every lever keeps the closed-loop error within 1 % of the frozen step's (docs/results/realtime.md).
AUTO_FAST_NODES = 30


def options_for(model) -> RTIOptions:
    r"""The preset for the problem in front of the controller: :data:`FAST` for a GNN (a model with
    ``linearize_frozen`` and ``with_forward_dtype``) on at least :data:`AUTO_FAST_NODES` nodes, where the period
    grows with ``M`` and the levers keep the error; :data:`EXACT` otherwise (the 4-node trunk, the baselines).

    Parameters
    ----------
    model : object
        The dynamics model (``graph.n_node`` nodes, or ``n_node``).
    """
    graph = getattr(model, "graph", None)
    n_node = getattr(graph, "n_node", getattr(model, "n_node", 1))
    levers = all(callable(getattr(model, name, None)) for name in ("linearize_frozen", "with_forward_dtype"))
    return FAST if levers and n_node >= AUTO_FAST_NODES else EXACT
