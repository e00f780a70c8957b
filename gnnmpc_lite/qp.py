r"""OSQP for the condensed QP :math:`\min \tfrac12 z^\top H z + g^\top z` s.t. :math:`l \le C z \le u`.

OSQP (Stellato et al. 2020) takes ``P = triu(H)`` and ``A = C`` in CSC form. :class:`QPSolver` sets OSQP up
once and afterwards only updates values (``update(q=, l=, u=, Px=, Ax=)``), keeping OSQP's iterate as the
warm start. The sparsity patterns are built explicitly, never by converting a dense array (which would drop
entries that happen to be exactly zero at set-up): a dense ``H`` gets the full upper triangle, a dense ``C``
the union of every nonzero it has shown so far. A problem whose size changes, or whose ``C`` grows a nonzero
outside the pattern, triggers a new set-up. The paper uses HPIPM; this is the deviation.
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass, fields

import numpy as np
import osqp
import scipy.sparse as sp

from ._checks import as_float_array

__all__ = ["QPError", "QPResult", "QPSettings", "QPSolver", "QPStatus"]


class QPStatus(str, enum.Enum):
    """Outcome of a solve or of a control step; compares equal to its string value (``QPStatus.SOLVED == "solved"``).

    The solver's outcomes map OSQP's statuses; ``SOLVER_ERROR`` is an exception inside OSQP (the workspace is
    dropped and set up afresh next time). The controller (:class:`~gnnmpc_lite.mpc.SQPRTIController`) adds
    ``NON_FINITE_MEASUREMENT``, ``NON_FINITE_DATA`` (the model's rollout or linearization) and
    ``NON_FINITE_SOLUTION``: one enum for both, so failures are told apart by type, not by message text.
    """

    SOLVED = "solved"
    SOLVED_INACCURATE = "solved_inaccurate"
    MAX_ITER_REACHED = "max_iter_reached"
    PRIMAL_INFEASIBLE = "primal_infeasible"
    PRIMAL_INFEASIBLE_INACCURATE = "primal_infeasible_inaccurate"
    DUAL_INFEASIBLE = "dual_infeasible"
    DUAL_INFEASIBLE_INACCURATE = "dual_infeasible_inaccurate"
    TIME_LIMIT_REACHED = "time_limit_reached"
    NON_CONVEX = "non_convex"
    NON_FINITE_DATA = "non_finite_data"
    INTERRUPTED = "interrupted"
    UNSOLVED = "unsolved"
    SOLVER_ERROR = "solver_error"
    NON_FINITE_MEASUREMENT = "non_finite_measurement"
    NON_FINITE_SOLUTION = "non_finite_solution"


_FROM_OSQP = {
    "OSQP_SOLVED": QPStatus.SOLVED,
    "OSQP_SOLVED_INACCURATE": QPStatus.SOLVED_INACCURATE,
    "OSQP_MAX_ITER_REACHED": QPStatus.MAX_ITER_REACHED,
    "OSQP_PRIMAL_INFEASIBLE": QPStatus.PRIMAL_INFEASIBLE,
    "OSQP_PRIMAL_INFEASIBLE_INACCURATE": QPStatus.PRIMAL_INFEASIBLE_INACCURATE,
    "OSQP_DUAL_INFEASIBLE": QPStatus.DUAL_INFEASIBLE,
    "OSQP_DUAL_INFEASIBLE_INACCURATE": QPStatus.DUAL_INFEASIBLE_INACCURATE,
    "OSQP_TIME_LIMIT_REACHED": QPStatus.TIME_LIMIT_REACHED,
    "OSQP_NON_CVX": QPStatus.NON_CONVEX,
    "OSQP_SIGINT": QPStatus.INTERRUPTED,
    "OSQP_UNSOLVED": QPStatus.UNSOLVED,
}


class QPError(RuntimeError):
    """Raised by :meth:`QPResult.raise_for_status` when a solve did not succeed."""


@dataclass(frozen=True)
class QPSettings:
    """OSQP settings, validated on construction (names as in OSQP 1.x).

    Parameters
    ----------
    eps_abs, eps_rel : float
        Absolute and relative tolerances (default 1e-4).
    eps_prim_inf, eps_dual_inf : float
        Infeasibility detection tolerances (default 1e-5).
    max_iter : int
        Iteration limit (default 4000).
    polishing : bool
        Refine the active set after ADMM (default False).
    time_limit : float or None
        Seconds per solve, ``None`` for no limit.
    rho, alpha, sigma : float
        ADMM step size, relaxation (in (0, 2)) and regularisation.
    adaptive_rho : bool
    scaling : int
        Ruiz equilibration iterations (>= 0).
    check_termination : int
        Check convergence every this many iterations (>= 1).
    verbose : bool
    """

    eps_abs: float = 1e-4
    eps_rel: float = 1e-4
    eps_prim_inf: float = 1e-5
    eps_dual_inf: float = 1e-5
    max_iter: int = 4000
    polishing: bool = False
    time_limit: float | None = None
    rho: float = 0.1
    alpha: float = 1.6
    sigma: float = 1e-6
    adaptive_rho: bool = True
    scaling: int = 10
    check_termination: int = 25
    verbose: bool = False

    def __post_init__(self):
        for name in ("eps_abs", "eps_rel", "eps_prim_inf", "eps_dual_inf", "rho", "alpha", "sigma"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise TypeError(f"`{name}` must be a finite float, got {v!r}")
        for name in ("eps_abs", "eps_rel", "eps_prim_inf", "eps_dual_inf"):
            if getattr(self, name) < 0:
                raise ValueError(f"`{name}` must be >= 0, got {getattr(self, name)}")
        if self.eps_abs == 0 and self.eps_rel == 0:
            raise ValueError("`eps_abs` and `eps_rel` must not both be 0")
        for name in ("rho", "sigma"):
            if getattr(self, name) <= 0:
                raise ValueError(f"`{name}` must be > 0, got {getattr(self, name)}")
        if not 0 < self.alpha < 2:
            raise ValueError(f"`alpha` must lie in (0, 2), got {self.alpha}")
        for name, low in (("max_iter", 1), ("scaling", 0), ("check_termination", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                raise ValueError(f"`{name}` must be an int >= {low}, got {v!r}")
        for name in ("polishing", "adaptive_rho", "verbose"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise TypeError(f"`{name}` must be a bool, got {getattr(self, name)!r}")
        if self.time_limit is not None and not (isinstance(self.time_limit, (int, float)) and self.time_limit > 0):
            raise ValueError(f"`time_limit` must be None or > 0 seconds, got {self.time_limit!r}")

    def osqp_kwargs(self) -> dict:
        """The keyword arguments for ``osqp.OSQP.setup``."""
        kw = {f.name: getattr(self, f.name) for f in fields(self)}
        kw["time_limit"] = 1e10 if self.time_limit is None else float(self.time_limit)
        for name in ("polishing", "adaptive_rho", "verbose"):
            kw[name] = bool(kw[name])
        kw["warm_starting"] = True
        return kw


@dataclass(frozen=True, eq=False)
class QPResult:
    r"""Result of :meth:`QPSolver.solve`.

    Attributes
    ----------
    x : ndarray, shape (n,)
        Primal solution (NaN when the status carries none).
    y : ndarray, shape (m,)
        Constraint multipliers.
    status : QPStatus
    iterations : int
    solve_time : float
        Wall-clock seconds of the whole :meth:`QPSolver.solve` call (value updates, set-up if any, ADMM).
    objective : float
        :math:`\tfrac12 x^\top H x + g^\top x` as reported by OSQP (NaN if unavailable).
    prim_res, dual_res : float
        Final residuals.
    setup : bool
        Whether this call (re)built the OSQP workspace.
    """

    x: np.ndarray
    y: np.ndarray
    status: QPStatus
    iterations: int
    solve_time: float
    objective: float = math.nan
    prim_res: float = math.nan
    dual_res: float = math.nan
    setup: bool = False

    @property
    def ok(self) -> bool:
        """True for ``solved`` and ``solved_inaccurate``."""
        return self.status in (QPStatus.SOLVED, QPStatus.SOLVED_INACCURATE)

    def raise_for_status(self) -> "QPResult":
        """Return ``self`` if :attr:`ok`, else raise :class:`QPError` naming the status."""
        if not self.ok:
            raise QPError(f"QP not solved: status {self.status.value} after {self.iterations} iterations")
        return self


class QPSolver:
    """Warm-started OSQP over a fixed sparsity pattern.

    Parameters
    ----------
    settings : QPSettings, optional
        Defaults to ``QPSettings()``.

    Examples
    --------
    >>> import numpy as np
    >>> from gnnmpc_lite.qpdata import CondensedQP
    >>> qp = CondensedQP(H=np.eye(2), g=np.array([-1.0, 0.0]), C=np.eye(2), l=-np.ones(2), u=0.5 * np.ones(2))
    >>> res = QPSolver().solve(qp)
    >>> res.status == "solved", np.round(res.x, 3).tolist()
    (True, [0.5, 0.0])
    """

    def __init__(self, settings: QPSettings | None = None):
        if settings is None:
            settings = QPSettings()
        if not isinstance(settings, QPSettings):
            raise TypeError(f"`settings` must be a QPSettings, got {type(settings).__name__}")
        self.settings = settings
        self._solver = None
        self._key = None  # (n, m, H pattern, C pattern) the workspace was built for
        self._A_val = None  # the values of C last given to OSQP

    def reset(self) -> None:
        """Forget the OSQP workspace; the next solve sets up from scratch."""
        self._solver, self._key, self._A_val = None, None, None

    def solve(self, qp, *, warm_start: bool = True, x_init=None, y_init=None) -> QPResult:
        """Solve ``qp`` (any object with ``H, g, C, l, u``; ``H`` and ``C`` dense arrays or scipy.sparse).

        Parameters
        ----------
        qp : CondensedQP or SparseQP
            ``H`` (n, n) symmetric PSD, ``g`` (n,), ``C`` (m, n), ``l``, ``u`` (m,).
        warm_start : bool
            Start from the previous solution (OSQP's stored iterate); ``False`` starts from zero.
        x_init, y_init : array_like, shape (n,) and (m,), optional
            Explicit warm start, e.g. the shifted previous solution.

        Returns
        -------
        QPResult
            Never raises for solver failure; the status says what happened (see :meth:`QPResult.raise_for_status`).
        """
        t0 = time.perf_counter()
        H, g, C, lo, up = qp.H, qp.g, qp.C, qp.l, qp.u
        for name, arr in (("H", H), ("g", g), ("C", C), ("l", lo), ("u", up)):
            if np.iscomplexobj(arr.data if sp.issparse(arr) else arr):
                raise TypeError(f"QP `{name}` must be real, got a complex array")
        g, lo, up = np.asarray(g, float), np.asarray(lo, float), np.asarray(up, float)
        n, m = g.shape[0], lo.shape[0]
        if H.shape != (n, n) or C.shape != (m, n) or up.shape != (m,) or g.ndim != 1:
            raise ValueError(f"QP shapes disagree: H {H.shape}, g {g.shape}, C {C.shape}, l {lo.shape}, u {up.shape}")
        if np.any(np.isnan(lo)) or np.any(np.isnan(up)) or np.any(lo > up):
            raise ValueError("`l` and `u` must be NaN-free with l <= u")
        Hd = H.data if sp.issparse(H) else H
        Cd = C.data if sp.issparse(C) else C
        if not (np.all(np.isfinite(Hd)) and np.all(np.isfinite(g)) and np.all(np.isfinite(Cd))):
            return _failed(QPStatus.NON_FINITE_DATA, n, m, t0)
        if n == 0:
            return _failed(QPStatus.SOLVER_ERROR, n, m, t0)
        if not sp.issparse(H) and not getattr(qp, "convex", False):  # the condenser's H: symmetric PSD by construction
            H = np.asarray(H, float)
            if np.any(np.abs(H - H.T) > 1e-9 * max(1.0, float(np.abs(H).max()))):
                raise ValueError("QP `H` must be symmetric (OSQP would read only its upper triangle)")
            if not _is_psd(H):
                return _failed(QPStatus.NON_CONVEX, n, m, t0)
        P_pat, P_val = _upper_pattern(H)
        A_pat, A_val = self._c_pattern(C, getattr(qp, "C_pattern", None))
        key = (n, m, P_pat, A_pat)
        fresh = self._key is None or not _same_key(key, self._key)
        xi = None if x_init is None else as_float_array(x_init, "x_init", (n,))
        yi = None if y_init is None else as_float_array(y_init, "y_init", (m,))
        try:
            if fresh:
                self._solver, self._key, self._A_val = None, None, None
                solver = osqp.OSQP()
                solver.setup(P=_csc(P_pat, P_val, (n, n)), q=g, A=_csc(A_pat, A_val, (m, n)), l=lo, u=up,
                             **self.settings.osqp_kwargs())
                self._solver, self._key = solver, key
            elif self._A_val is not None and np.array_equal(A_val, self._A_val):
                self._solver.update(q=g, l=lo, u=up, Px=P_val)  # C unchanged (e.g. only input bounds)
            else:
                self._solver.update(q=g, l=lo, u=up, Px=P_val, Ax=A_val)
            self._A_val = A_val
            if xi is not None or yi is not None:
                self._solver.warm_start(x=xi, y=yi)
            elif not warm_start and not fresh:
                self._solver.warm_start(x=np.zeros(n), y=np.zeros(m))
            res = self._solver.solve(raise_error=False)
        except Exception:  # inside OSQP (arguments were checked above): report it, set up afresh next time
            self.reset()
            return _failed(QPStatus.SOLVER_ERROR, n, m, t0)
        info = res.info
        status = _status(info.status_val)
        x = np.array(res.x, dtype=float) if res.x is not None else np.full(n, np.nan)
        y = np.array(res.y, dtype=float) if res.y is not None else np.full(m, np.nan)
        return QPResult(x=x, y=y, status=status, iterations=int(info.iter), solve_time=time.perf_counter() - t0,
                        objective=float(info.obj_val), prim_res=float(info.prim_res), dual_res=float(info.dual_res),
                        setup=fresh)

    def _c_pattern(self, C, fixed=None):
        """Pattern of ``C`` and its values: the condenser's fixed pattern if given (compared by identity, no
        scan), its own structure if sparse, else the union of nonzeros seen so far."""
        if fixed is not None and C.shape == fixed.shape:
            return ("fixed", fixed), np.asarray(C)[fixed.rows, fixed.cols]
        if sp.issparse(C):
            Cc = sp.csc_matrix(C)
            Cc.sort_indices()
            return (Cc.indptr.copy(), Cc.indices.copy()), Cc.data.astype(float)
        C = np.asarray(C, dtype=float)
        nz = C != 0
        if self._key is not None and len(self._key[3]) == 3 and self._key[3][2].shape == C.shape:
            old = self._key[3][2]
            if not np.any(nz & ~old):
                nz = old  # still inside the pattern: zeros stay explicit
            else:
                nz = nz | old
        cols, rows = np.nonzero(nz.T)  # column-major order = CSC order
        indptr = np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=C.shape[1]))])
        return (indptr, rows, nz), C[rows, cols]


def _failed(status, n, m, t0) -> QPResult:
    return QPResult(np.full(n, np.nan), np.full(m, np.nan), status, 0, time.perf_counter() - t0)


def _is_psd(H: np.ndarray) -> bool:
    """Whether ``H`` is positive semidefinite up to a relative 1e-9 shift (one Cholesky, ~n^3/3 flops)."""
    shift = 1e-9 * max(1.0, float(np.max(np.abs(np.diag(H)))))
    try:
        np.linalg.cholesky(H + shift * np.eye(H.shape[0]))
    except np.linalg.LinAlgError:
        return False
    return True


def _upper_pattern(H):
    """CSC pattern and values of ``triu(H)``: the full upper triangle for a dense ``H``."""
    if sp.issparse(H):
        U = sp.csc_matrix(sp.triu(sp.csc_matrix(H), format="csc"))
        U.sort_indices()
        return (U.indptr.copy(), U.indices.copy()), U.data.astype(float)
    H = np.asarray(H, dtype=float)
    n = H.shape[0]
    rows, cols = _triu_csc(n)
    return ("dense", n), H[rows, cols]


_TRIU_CACHE: dict = {}


def _triu_csc(n):
    if n not in _TRIU_CACHE:
        cols = np.repeat(np.arange(n), np.arange(1, n + 1))
        rows = np.concatenate([np.arange(j + 1) for j in range(n)]) if n else np.zeros(0, int)
        _TRIU_CACHE[n] = (rows, cols)
    return _TRIU_CACHE[n]


def _csc(pattern, values, shape) -> sp.csc_matrix:
    if isinstance(pattern[0], str) and pattern[0] == "fixed":
        return sp.csc_matrix((values, pattern[1].indices, pattern[1].indptr), shape=shape)
    if isinstance(pattern[0], str):
        n = pattern[1]
        rows, _ = _triu_csc(n)
        indptr = np.concatenate([[0], np.cumsum(np.arange(1, n + 1))])
        return sp.csc_matrix((values, rows, indptr), shape=shape)
    return sp.csc_matrix((values, pattern[1], pattern[0]), shape=shape)


def _same_key(a, b) -> bool:
    if a[0] != b[0] or a[1] != b[1]:
        return False
    for pa, pb in ((a[2], b[2]), (a[3], b[3])):
        fa, fb = isinstance(pa[0], str) and pa[0] == "fixed", isinstance(pb[0], str) and pb[0] == "fixed"
        if fa or fb:
            if not (fa and fb) or pa[1] is not pb[1]:
                return False
        elif isinstance(pa[0], str) or isinstance(pb[0], str):
            if pa != pb:
                return False
        elif not (np.array_equal(pa[0], pb[0]) and np.array_equal(pa[1], pb[1])):
            return False
    return True


def _status(value) -> QPStatus:
    """Map OSQP's integer status code (``osqp.SolverStatus``) to :class:`QPStatus`."""
    try:
        name = osqp.SolverStatus(int(value)).name
    except ValueError:
        return QPStatus.UNSOLVED
    return _FROM_OSQP.get(name, QPStatus.UNSOLVED)
