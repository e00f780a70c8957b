r"""SQP-RTI model predictive control with a graph model (Algorithm 1 of Eberhard et al.).

At every control step ``t`` with measurement :math:`x(t)` the controller performs one real-time iteration:

1. nominal: :math:`\hat u = (u^*_1, \dots, u^*_{N-1}, u^*_{N-1})` (the previous solution shifted, last input
   repeated) and :math:`\hat x = \operatorname{rollout}(x(t), \hat u)`; initially (and after a reset)
   :math:`\hat x_k = x(t)`, :math:`\hat u_k = 0` (:class:`~gnnmpc_lite.control.nominal.NominalSource`);
2. linearization: affine stage models :math:`x_{k+1} \approx A_k x_k + B_k u_k + c_k`, exact at the nominal;
3. condensing (Theorem 1, a :class:`~gnnmpc_lite.condensing.Condenser` set up once): a QP in the *absolute* inputs
   :math:`u = (u_0, \dots, u_{N-1})`, because the affine term :math:`c_k` carries the nominal;
4. the QP solved warm-started at :math:`\hat u`; :math:`u^*_0` is applied (through the optional low-pass).

The two phases of RTI are two public calls, as acados' ``rti_phase``: :meth:`SQPRTIController.feedback` needs
:math:`x(t)` and returns the input; :meth:`SQPRTIController.prepare` runs after the input is sent. With
``options.phases = "single"`` the feedback does steps 1-4 and the preparation only predicts the next measurement
for the offset-free estimate; with ``"split"`` the preparation does steps 1-3 for the predicted
:math:`\hat x(t+1)` and hands the next feedback one :class:`Preparation`, which then only completes the affine
terms for the measured :math:`x(t+1)` and solves. :meth:`~SQPRTIController.step` is the two in turn.

The controller is composed of public parts passed in, as acados joins an OCP and a solver (the class docstring
lists them); the last ``options.history`` steps' statuses and timings are kept
(:class:`~gnnmpc_lite.control.steplog.StepLog`).

One RTI step is one Gauss-Newton SQP iteration from the nominal, so the controller's input converges to the SQP
solution as the nominal settles. Where we deviate from the paper: OSQP (or DAQP) replaces HPIPM, and the QP's
failure (infeasible, iteration limit, non-finite data, a solver error) is handled by a fallback instead of
stopping. :func:`~gnnmpc_lite.oracles.algorithm1.algorithm1_step` is steps 1-4 as a literal loop.

Failures by type: a non-finite measurement, a :class:`~gnnmpc_lite.errors.NonFiniteError` (or
``FloatingPointError``/``LinAlgError``) from the model, and every non-solved :class:`~gnnmpc_lite.qp.QPStatus`
become a status and the fallback: apply the shifted previous plan clipped to the input bounds; count the
failure; after ``max_failures`` consecutive failures reset the nominal to :math:`(x(t), 0)`. The returned input is
always finite and within bounds. Any other exception (a bug in a user's hook) propagates, so a robot's context
manager turns the torque off.
"""

from __future__ import annotations

import time

import numpy as np

from .._checks import as_float_array
from ..condensing import Condenser
from ..errors import NonFiniteError
from ..ocp import OCP
from ..qp import QPSolver, QPStatus
from ..terms import CostTerms, NodeRows
from .nominal import NominalSource, shifted_plan_nominal
from .offset_free import OffsetFreeModel
from .options import EXACT, Hooks, RTIOptions
from .preparation import Preparation, prepared_qp
from .parts import MODEL_FAILURES, as_measurement, check_parts, fallback_plan, hook_result, solved
from .signals import low_pass, reference_window
from .steplog import TIMING_KEYS, StepLog

__all__ = ["Preparation", "SQPRTIController", "TIMING_KEYS"]

class SQPRTIController:
    r"""Algorithm 1: one SQP real-time iteration per control step (see the module docstring).

    Parameters
    ----------
    model : object
        Exposes ``nu``, ``dt``, ``step(x, u)``, ``rollout(x0 (M, nx), us (N, nu)) -> (N+1, M, nx)`` and
        ``linearize(xs (N, M, nx), us (N, nu)) -> LinearGraphDynamics``, optionally
        ``linearize_rollout(x0, us) -> (xs, lin)`` (one sweep), ``linearize_frozen`` (frozen sensitivities) and
        ``with_forward_dtype`` (``precision="float32"``), e.g. ``GNNDynamics``. The control period is ``model.dt``.
    ocp : OCP
        Template problem: weights, bounds, constraints, rate penalty ``OCP.rate``. Its ``x_ref`` is used unless a
        reference is set with :meth:`set_reference`.
    condenser : object, optional
        Anything with ``update_trusted(lin, x_ref (N+1, M, nx), x0 (M, nx), u_prev (nu,), node_rows, cost_terms)
        -> CondensedQP`` for this ``ocp``'s structure (optionally ``prepare`` and ``needs_linearization``); default
        a :class:`~gnnmpc_lite.condensing.Condenser` on the model's graph, built at the first step and again
        whenever :attr:`ocp` is assigned. A condenser passed in stays, so assign a matching one with a new OCP.
    solver : object, optional
        Anything with ``solve_trusted(qp, x_init=z)`` or ``solve(qp, x_init=z)`` returning a result with ``x``,
        ``status`` and ``ok``; default ``QPSolver(backend=options.qp_backend)``.
    options : RTIOptions
        Every other choice (:mod:`~gnnmpc_lite.control.options`); the presets are ``EXACT`` (default) and ``FAST``.
    hooks : Hooks, optional
        Per-step node rows and cost terms at the nominal.
    u_init : array_like, shape (nu,), optional
        Input assumed applied before the first step (filter state, rate penalty); default zeros clipped to the
        bounds.

    Attributes
    ----------
    disturbance : OffsetFreeModel or None
        The offset-free estimator (``None`` without ``options.offset_free``).
    nominal_source : NominalSource
        Where the nominal comes from (its counters say how many nominals were reused).
    """

    def __init__(self, model, ocp: OCP, *, condenser=None, solver=None, options: RTIOptions = EXACT,
                 hooks: Hooks | None = None, u_init=None):
        hooks = Hooks() if hooks is None else hooks
        self.model = check_parts(model, ocp, condenser, solver, options, hooks)  # in the options' precision
        self.options, self.hooks = options, hooks
        self.disturbance = None
        if options.offset_free is not None:  # predict with F(x, u) + D w, estimate w from each measurement
            self.model = self.disturbance = OffsetFreeModel(self.model, options.offset_free)
        self.nominal_source = NominalSource(options.prediction, options.sensitivities)
        self._given_condenser = condenser
        self.ocp = ocp
        self.solver = QPSolver(backend=options.qp_backend) if solver is None else solver
        self._solve = getattr(self.solver, "solve_trusted", None) or self.solver.solve
        self._log = StepLog(TIMING_KEYS, options.history)
        nu = ocp.nu
        self._u_init = np.clip(np.zeros(nu) if u_init is None else as_float_array(u_init, "u_init", (nu,)),
                               self._lo, self._hi)
        self.reference = None
        self.reset()

    @property
    def dt(self) -> float:
        """The control period (s): the model's ``dt``."""
        return float(self.model.dt)

    @property
    def ocp(self) -> OCP:
        """The template OCP; assigning a new one sets the condenser up again at the next step."""
        return self._ocp

    @ocp.setter
    def ocp(self, ocp: OCP) -> None:
        if not isinstance(ocp, OCP):
            raise TypeError(f"`ocp` must be an OCP, got {type(ocp).__name__}")
        self._ocp = ocp
        self._lo, self._hi = np.asarray(ocp.u_min), np.asarray(ocp.u_max)
        self.condenser = self._given_condenser  # the default one is built at the next step
        self._preparation = None
        self._shape = (ocp.horizon, ocp.nu)
        self.nominal_source.forget()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget the nominal, the preparation, the filter state, the counters and the timings (the reference is
        kept)."""
        self.u_plan = None  # (N, nu) last solution (or fallback plan), made at measurement self.last_x0
        self._x0 = None
        self.u_applied = self._u_init.copy()
        self.n = 0  # step counter (index into the reference)
        self.failures = 0  # total failures
        self.consecutive_failures = 0
        self.last_status = None
        self.last_qp = self.last_result = self.last_lin = None
        self._last_parts = None
        self._preparation = None  # for the next feedback
        self._pending, self._pending_x = False, None  # a feedback not yet prepared, and its finite measurement
        self.nominal_source.forget()
        self._log.clear()
        if self.disturbance is not None:
            self.disturbance.reset()

    def reset_nominal(self) -> None:
        """Drop the nominal and anything prepared from it: the next step starts from :math:`(x(t), 0)` again."""
        self.u_plan = None
        self._preparation = None
        self.nominal_source.forget()

    def set_reference(self, reference) -> None:
        """Track ``reference`` (``Reference`` or array ``(T, M, nx)``) from step 0; resets the step counter."""
        # finite here, so a NaN sample cannot surface from feedback() in the middle of a run
        x = as_float_array(getattr(reference, "x", reference), "reference", (None, self.ocp.n_node, self.ocp.nx))
        if x.shape[0] < 1:
            raise ValueError(f"`reference` must have at least one sample, got shape {x.shape}")
        self.reference = x
        self.n = 0
        self._preparation = None

    @property
    def preparation(self) -> Preparation | None:
        """What the last :meth:`prepare` handed the next :meth:`feedback` (``None`` without one)."""
        return self._preparation

    @property
    def timings(self) -> dict:
        """Per-step times in seconds of the last ``history`` steps, ``{key: ndarray (steps,)}`` for ``key`` in
        :data:`TIMING_KEYS`, oldest first."""
        return self._log.timings

    @property
    def statuses(self) -> list:
        """The :class:`~gnnmpc_lite.qp.QPStatus` of each of the last ``history`` steps, oldest first."""
        return self._log.statuses

    @property
    def history(self) -> int:
        """How many of the most recent steps :attr:`statuses` and :attr:`timings` keep."""
        return self._log.capacity

    @property
    def last_x0(self) -> np.ndarray | None:
        """The last finite measurement ``(M, nx)`` the controller planned from (``None`` before one)."""
        return self._x0

    # ------------------------------------------------------------------ the step's problem
    def _x_ref(self) -> np.ndarray:
        """The reference window ``(N+1, M, nx)`` of the current step (trusted: validated when set)."""
        x_ref = self.ocp.x_ref if self.reference is None else reference_window(
            self.reference, self.n, self.options.reference_shift, self.ocp.horizon)
        return x_ref if self.disturbance is None else self.disturbance.shifted_reference(x_ref, self.ocp.Q)

    def ocp_now(self) -> OCP:
        """The OCP of the current step before its nominal-dependent terms: the reference window shifted by
        ``reference_shift`` and ``u_prev`` = the last applied input (see :attr:`last_ocp` for the hooks' terms)."""
        return self.ocp.replace(x_ref=self._x_ref(), u_prev=self.u_applied)

    @property
    def last_ocp(self) -> OCP | None:
        """The OCP the last step condensed, hooks' node rows and cost terms included (``None`` before a step):
        ``condense(ctrl.last_lin, ctrl.last_ocp, x)`` equals ``ctrl.last_qp``."""
        if self._last_parts is None:
            return None
        x_ref, u_prev, rows, cost = self._last_parts
        return self.ocp.replace(x_ref=x_ref, u_prev=u_prev, node_rows=rows, cost_terms=cost)

    def nominal(self, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r"""Step 1 without reuse: :math:`(\hat x, \hat u)` — the shifted plan rolled out from ``x0``, or
        :math:`(x_0, 0)`. Returns ``x_hat (N+1, M, nx)`` and ``u_hat (N, nu)``."""
        return shifted_plan_nominal(self.model, x0, self._shifted_plan(), self._shape)

    def _shifted_plan(self) -> np.ndarray | None:
        r""":math:`(u^*_1, \dots, u^*_{N-1}, u^*_{N-1})`, the previous plan shifted by one stage (``None`` without one)."""
        if self.u_plan is None:
            return None
        return np.concatenate([self.u_plan[1:], self.u_plan[-1:]], axis=0)

    def _predict(self, x_start, times):
        """Steps 1-2 from ``x_start``: ``(x_hat, u_hat, lin)``, timed into ``times`` (``lin`` ``None`` for a condenser
        that holds its own prediction)."""
        t0 = time.perf_counter()
        if not self._linearizes:
            x_hat, u_hat = self.nominal(x_start)
            times["shift"] += time.perf_counter() - t0
            if not np.all(np.isfinite(x_hat)):
                raise NonFiniteError("the model's nominal rollout is not finite")
            return x_hat, u_hat, None
        reused_of = self.disturbance is not None and self.options.reuses  # F's nominal, c_k + D w (offset_free.py)
        model = self.disturbance.inner if reused_of else self.model
        nominal = self.nominal_source.nominal(model, x_start, self._shifted_plan(), self._shape)
        t1 = time.perf_counter() if nominal.x_hat is not None else t0  # else the rollout is in the sweep
        x_hat, lin = self.nominal_source.linearization(model, x_start, nominal)
        lin = self.disturbance.with_estimate(lin) if reused_of else lin
        times["shift"] += t1 - t0
        times["linearize"] += time.perf_counter() - t1
        return x_hat, nominal.u_hat, lin

    def _hooks(self, x_hat):
        """The hooks' node rows and cost rows at the nominal ``x_hat`` for the current step (``None`` without)."""
        h = self.hooks
        rows = None if h.constraint_fn is None else hook_result(h.constraint_fn(x_hat, self.n), NodeRows,
                                                                 "constraint_fn")
        cost = None if h.cost_fn is None else hook_result(h.cost_fn(x_hat, self.n), CostTerms, "cost_fn")
        return rows, cost

    def _condenser_for(self, lin):
        """The condenser: the one passed in, or the default one built at the first step on the model's graph."""
        if self.condenser is None:
            self.condenser = Condenser(lin.graph, self.ocp)
        return self.condenser

    @property
    def _linearizes(self) -> bool:
        """Whether the condenser needs the stage models (``False``: it holds its own constant prediction)."""
        return getattr(self.condenser, "needs_linearization", True)

    # ------------------------------------------------------------------ the two phases
    def feedback(self, x) -> np.ndarray:
        r"""RTI's feedback phase: measurement ``x (M, nx)`` -> input ``(nu,)`` to send now (always finite, within
        bounds).

        Completes the prepared QP for :math:`x(t)` (``phases="split"``, after a :meth:`prepare`) or runs steps 1-4
        from :math:`x(t)`, solves, and applies :math:`u^*_0`. Records the status (``last_status``, a
        :class:`~gnnmpc_lite.qp.QPStatus`), the plan ``u_plan (N, nu)`` (:meth:`plan_states` gives its predicted
        states) and the step's timings. Call :meth:`prepare` after sending the input.
        """
        t_start, c_start = time.perf_counter(), time.thread_time()
        N, nu = self._shape
        x0 = as_measurement(x, (self.ocp.n_node, self.ocp.nx))
        times = dict.fromkeys(TIMING_KEYS, 0.0)
        status, u_star = QPStatus.NON_FINITE_MEASUREMENT, None
        u_shift = self._shifted_plan()  # the fallback plan, should this step fail
        prep, self._preparation = self._preparation, None
        measured = bool(np.all(np.isfinite(x0)))
        if measured:
            x0 = x0.copy()  # the caller may reuse its state buffer; plan_states must not see the change
            self._x0 = x0
            if self.disturbance is not None:  # the estimate from the last prediction's error
                self.disturbance.observe(x0)
            try:
                if prep is not None and prep.step == self.n:  # the prepared QP, completed for x(t)
                    u_hat, lin, x_ref, rows, cost = prep.u_hat, prep.lin, prep.x_ref, prep.rows, prep.cost
                    t2 = time.perf_counter()
                    qp = prep.qp.feedback(x0)
                else:
                    x_hat, u_hat, lin = self._predict(x0, times)
                    t2 = time.perf_counter()
                    rows, cost = self._hooks(x_hat)
                    x_ref = self._x_ref()
                    qp = self._condenser_for(lin).update_trusted(lin, x_ref, x0, self.u_applied, rows, cost)
                t3 = time.perf_counter()
                result = self._solve(qp, x_init=u_hat.ravel())
                t4 = time.perf_counter()
                times.update(condense=t3 - t2, solve=t4 - t3)
                self.last_qp, self.last_result, self.last_lin = qp, result, lin
                self._last_parts = (x_ref, self.u_applied.copy(), rows, cost)
                status = QPStatus(getattr(result.status, "value", result.status))
                z = np.asarray(result.x, dtype=float)
                if solved(result) and z.shape == (N * nu,) and np.all(np.isfinite(z)):
                    u_star = np.clip(z.reshape(N, nu), self._lo, self._hi)
                elif solved(result):
                    status = QPStatus.NON_FINITE_SOLUTION
            except MODEL_FAILURES:
                status = QPStatus.NON_FINITE_DATA
        self.last_status = status
        if u_star is not None:
            self.consecutive_failures = 0
            self.u_plan = u_star
        else:
            u_star = self._fallback(u_shift)
        u = np.clip(low_pass(self.u_applied, u_star[0], self.dt, self.options.filter_time_constant),
                    self._lo, self._hi)
        if not np.all(np.isfinite(u)):  # cannot happen with finite plans; the last line of defence
            u = np.clip(np.zeros(nu), self._lo, self._hi)
        self.u_applied = u
        self.n += 1
        times["feedback"] = times["total"] = time.perf_counter() - t_start
        times["feedback_cpu"] = times["cpu"] = time.thread_time() - c_start
        self._log.append(times, status)
        self._pending, self._pending_x = True, (x0 if measured else None)
        return u.copy()

    def prepare(self) -> Preparation | None:
        r"""RTI's preparation phase, after the input of the last :meth:`feedback` is sent.

        Stores the offset-free prediction of the next measurement, and with ``phases="split"`` predicts
        :math:`\hat x(t+1) = f(x(t), u(t))`, rolls the shifted plan out from it, linearizes, evaluates the hooks and
        condenses everything that does not need :math:`x(t+1)` (``condenser.prepare``). Returns the
        :class:`Preparation` the next feedback completes (``None`` when there is nothing to prepare: single phase,
        no plan, a non-finite measurement, or a model failure, after which the next step runs single-phase). Its
        time is added to the last step's ``prepare``, ``total`` and ``cpu`` timings.
        """
        if not self._pending:
            return None
        t0, c0 = time.perf_counter(), time.thread_time()
        x0, self._pending, self._pending_x = self._pending_x, False, None
        times = dict.fromkeys(("shift", "linearize", "condense"), 0.0)
        if self.disturbance is not None:  # predict the next measurement, now that the input is known
            self.disturbance.applied(np.full(self.ocp.x_ref.shape[1:], np.nan) if x0 is None else x0,
                                     self.u_applied)
        if self.options.phases == "split" and x0 is not None and self.u_plan is not None:
            try:
                x_pred = self.model.step(x0, self.u_applied)
                x_hat, u_hat, lin = self._predict(x_pred, times)
                t1 = time.perf_counter()
                rows, cost = self._hooks(x_hat)
                x_ref, u_prev = self._x_ref(), self.u_applied.copy()
                qp = prepared_qp(self._condenser_for(lin), lin, x_ref, u_prev, rows, cost)
                self._preparation = Preparation(self.n, qp, u_hat, lin, x_ref, u_prev, rows, cost)
                times["condense"] += time.perf_counter() - t1
            except MODEL_FAILURES:  # the next step runs single-phase, from a fresh nominal
                self._preparation = None
                self.nominal_source.forget()
        times.update(prepare=time.perf_counter() - t0)
        times.update(total=times["prepare"], cpu=time.thread_time() - c0)
        self._log.add_to_last(times)
        return self._preparation

    def step(self, x) -> np.ndarray:
        r"""One control step: :meth:`feedback` then :meth:`prepare`; measurement ``x (M, nx)`` -> applied input
        ``(nu,)`` (always finite, within bounds)."""
        u = self.feedback(x)
        self.prepare()
        return u

    def _fallback(self, u_hat):
        """Failure: shifted previous plan clipped to the bounds, else hold the last input; maybe reset."""
        self.failures += 1
        self.consecutive_failures += 1
        self.nominal_source.forget()  # the next nominal is a fresh rollout
        plan = fallback_plan(u_hat, self.u_applied, self._lo, self._hi, self._shape)
        if self.consecutive_failures >= self.options.max_failures:
            self.reset_nominal()
            self.consecutive_failures = 0
        else:
            self.u_plan = plan
        return plan

    def plan_states(self, x0=None) -> np.ndarray | None:
        """Model prediction ``(N+1, M, nx)`` of the current plan from the last finite measurement (or ``x0``);
        ``None`` without a plan."""
        if self.u_plan is None:
            return None
        x0 = self._x0 if x0 is None else np.asarray(x0, float)
        if x0 is None:
            return None
        return self.model.rollout(x0, self.u_plan)
