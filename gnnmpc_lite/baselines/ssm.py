r"""Spectral-submanifold (SSM) baseline: delay embedding, projection, polynomial decoder and reduced dynamics.

After Alora et al. 2025 (the ASL trunk stack's ``DelaySSM``): the delay-embedded end-effector positions
:math:`s_t` (:mod:`.embedding`), taken relative to the rest pose and scaled, :math:`\hat s = (s - s_\ast)/\sigma`,
live near an attracting low-dimensional spectral submanifold. With an encoder :math:`W \in \mathbb R^{n_s \times r}`

.. math::

    \eta = W^\top \hat s, \qquad
    \hat s \approx D_1 \eta + D_{\ge 2}\, \phi_{\mathrm{dec}}(\eta), \qquad
    \eta_{t+1} = R_0 + R^\top \phi_{\mathrm{dyn}}(\eta_t) + B^\top u_t ,

with :math:`\phi` the monomials of degree 2..q (decoder) and 1..p (dynamics), :math:`D, R, B` from ridge least
squares on the one-step data; the additive constant input matrix is the ASL stack's control model. We fit the
reduced dynamics in discrete time at the plant's :math:`\Delta t` (the ASL stack fits continuous time).

Two projections (``projection=``):

* ``"orthogonal"`` (Alora et al.): :math:`W = V_r`, the leading right singular vectors of the embedded data,
  an orthogonal projection onto the leading subspace;
* ``"optimal"`` (after Buurmeijer et al. 2025): an oblique projection along the fast dynamics, from
  :func:`.ssm_projection.optimal_encoder` (spectral projection of a linear fit, refined on the multi-step
  prediction error).

The output is the tip position of :math:`y_t` in the decoded :math:`s`, a nonlinear function of :math:`\eta`, so
the MPC's cost is Gauss-Newton in the output (:mod:`.adapter`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from .._checks import as_float_array, as_int
from ..gnn.linear import LinearGraphDynamics
from .embedding import OUTPUTS, DelayModel, measured_outputs, training_embeddings
from .poly import check_exponents, check_model_scalars, poly_features, poly_jacobian
from .ssm_fit import fit_ssm_arrays
from .ssm_projection import optimal_encoder

__all__ = ["SSMModel", "fit_ssm", "fit_ssm_arrays", "ssm_arrays", "ssm_from_arrays", "PROJECTIONS", "DIVERGED"]

PROJECTIONS = ("orthogonal", "optimal")
#: Largest reduced-state entry :math:`|\eta_j|` a rollout may reach. :math:`\eta` is the embedded data scaled by
#: its standard deviation (the training states lie within a few units); a polynomial dynamics that has left the
#: data by a thousand of them has diverged, and each further step would square it on the way to overflow.
DIVERGED = 1e3


@dataclass(eq=False)
class SSMModel(DelayModel):
    r"""Reduced model of the module docstring. Build with :func:`fit_ssm`.

    Parameters
    ----------
    W : ndarray, shape (n_s, r)
        Encoder, :math:`\eta = W^\top (s - s_\ast)/\sigma`.
    s_rest : ndarray, shape (n_s,)
    scale : float
        :math:`\sigma`.
    D : ndarray, shape (r + K_dec, n_s)
        Decoder :math:`[D_1; D_{\ge 2}]` (rows: linear terms, then the monomials ``dec_exp``).
    dec_exp, dyn_exp : ndarray of int, shapes (K_dec, r), (K_dyn, r)
    R : ndarray, shape (1 + K_dyn, r)
        :math:`[R_0; R]`.
    Bu : ndarray, shape (nu, r)
        :math:`B` (rows per input).
    """

    W: np.ndarray
    s_rest: np.ndarray
    scale: float
    D: np.ndarray
    dec_exp: np.ndarray
    dyn_exp: np.ndarray
    R: np.ndarray
    Bu: np.ndarray
    dt: float
    n_node: int
    outputs: str = "tip"
    delays: int = 4
    projection: str = "orthogonal"
    meta: dict = field(default_factory=dict)

    kind = "ssm"

    def __post_init__(self):
        if self.outputs not in OUTPUTS:
            raise ValueError(f"`outputs` must be one of {OUTPUTS}, got {self.outputs!r}")
        if self.projection not in PROJECTIONS:
            raise ValueError(f"`projection` must be one of {PROJECTIONS}, got {self.projection!r}")
        self.W = as_float_array(self.W, "W", (None, None))
        n_s, r = self.W.shape
        self.s_rest = as_float_array(self.s_rest, "s_rest", (n_s,))
        self.dec_exp = check_exponents(np.reshape(self.dec_exp, (-1, r)), "dec_exp", (None, r))
        self.dyn_exp = check_exponents(np.reshape(self.dyn_exp, (-1, r)), "dyn_exp", (None, r))
        self.D = as_float_array(self.D, "D", (r + self.dec_exp.shape[0], n_s))
        self.R = as_float_array(self.R, "R", (1 + self.dyn_exp.shape[0], r))
        self.Bu = as_float_array(self.Bu, "Bu", (None, r))
        self.scale = float(self.scale)
        self.dt, self.n_node, self.delays = check_model_scalars(self.dt, self.n_node, self.delays)
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"`scale` must be a finite number > 0, got {self.scale}")
        self.nx, self.nu = r, self.Bu.shape[0]
        n_y = 3 if self.outputs == "tip" else 3 * self.n_node
        if n_s != n_y * (self.delays + 1):
            raise ValueError(f"{n_s} embedded coordinates do not match outputs={self.outputs!r} with delays={self.delays}")
        tip0 = 0 if self.outputs == "tip" else 3 * (self.n_node - 1)
        self._tip = np.arange(tip0, tip0 + 3)

    # ------------------------------------------------------------------ maps
    def encode_embedding(self, s) -> np.ndarray:
        return ((np.asarray(s, dtype=float) - self.s_rest) / self.scale) @ self.W

    def decode(self, eta) -> np.ndarray:
        r"""Embedded outputs :math:`s = s_\ast + \sigma (D_1 \eta + D_{\ge 2} \phi(\eta))`, ``(..., r)`` -> ``(..., n_s)``."""
        eta = np.asarray(eta, dtype=float)
        feats = np.concatenate([eta, poly_features(eta, self.dec_exp)], axis=-1)
        return self.s_rest + self.scale * (feats @ self.D)

    def _f(self, eta, u):
        return self.R[0] + poly_features(eta, self.dyn_exp) @ self.R[1:] + u @ self.Bu

    def rollout(self, z0, us) -> np.ndarray:
        r"""Reduced rollout from ``z0 (1, r)`` under ``us (T, nu)``: ``(T+1, 1, r)``.

        A diverging rollout is stopped: the first predicted stage outside :math:`|\eta_j| \le` :data:`DIVERGED`
        and every later one are NaN (all of them when ``z0`` is outside), so a controller sees a non-finite
        prediction (:class:`~gnnmpc_lite.errors.NonFiniteError`, then its fallback plan) and a score sees NaN,
        never an overflow.
        """
        z0 = self.check_state(z0)
        us = as_float_array(us, "us", (None, self.nu))
        out = np.full((us.shape[0] + 1, 1, self.nx), np.nan)
        out[0] = eta = z0[0]
        if not np.all(np.abs(eta) <= DIVERGED):
            return out
        for k in range(us.shape[0]):
            eta = self._f(eta, us[k])
            if not np.all(np.abs(eta) <= DIVERGED):
                break
            out[k + 1, 0] = eta
        return out

    def linearize(self, zs, us) -> LinearGraphDynamics:
        r""":math:`A_k = R^\top \partial\phi/\partial\eta(\hat\eta_k)`, :math:`B_k = B^\top`,
        :math:`c_k = f(\hat\eta_k, \hat u_k) - A_k \hat\eta_k - B_k \hat u_k`; ``zs (N, 1, r)``, ``us (N, nu)``."""
        zs = as_float_array(zs, "zs", (None, 1, self.nx))
        n = zs.shape[0]
        us = as_float_array(us, "us", (n, self.nu))
        eta = zs[:, 0]
        A = np.einsum("kr,nkj->nrj", self.R[1:], poly_jacobian(eta, self.dyn_exp))
        B = np.broadcast_to(self.Bu.T, (n, self.nx, self.nu))
        c = self._f(eta, us) - np.einsum("nrj,nj->nr", A, eta) - us @ self.Bu
        return LinearGraphDynamics(A_self=A[:, None], A_edge=np.zeros((n, 0, self.nx, self.nx)),
                                   B=B[:, None].copy(), c=c[:, None], graph=self.graph)

    def output(self, z) -> np.ndarray:
        """End-effector position from the decoder: ``z (..., 1, r)`` -> ``(..., 3)``."""
        return self.decode(np.asarray(z)[..., 0, :])[..., self._tip]

    def output_jacobian(self, z) -> np.ndarray:
        """``d output / d z``: ``z (..., 1, r)`` -> ``(..., 3, r)``."""
        eta = np.asarray(z, dtype=float)[..., 0, :]
        J = poly_jacobian(eta, self.dec_exp)  # (..., K, r)
        D1, D2 = self.D[:self.nx, self._tip], self.D[self.nx:, self._tip]  # (r, 3), (K, 3)
        return self.scale * (D1.T + np.einsum("kt,...kr->...tr", D2, J))


def fit_ssm(x, u, dt: float, *, outputs: str = "tip", delays: int = 4, dim: int = 4, dec_degree: int = 2,
            dyn_degree: int = 3, ridge: float = 1e-6, projection: str = "orthogonal", refine: int = 20,
            meta=None) -> SSMModel:
    r"""Fit the trunk SSM model on trajectories ``x (n, T+1, M, 6)``, ``u (n, T, nu)`` (module docstring).

    ``x[:, 0]`` must be the rest pose (the trajectories start from ``reset``): it is :math:`s_\ast`.
    ``refine`` is the number of alternating rounds of the optimal projection (ignored for ``"orthogonal"``).
    """
    x = as_float_array(x, "x", (None, None, None, 6))
    u = as_float_array(u, "u", (x.shape[0], x.shape[1] - 1, None))
    if projection not in PROJECTIONS:
        raise ValueError(f"`projection` must be one of {PROJECTIONS}, got {projection!r}")
    if outputs not in OUTPUTS:
        raise ValueError(f"`outputs` must be one of {OUTPUTS}, got {outputs!r}")
    delays, dim = as_int(delays, "delays", low=0), as_int(dim, "dim", low=1)
    dec_degree, dyn_degree = as_int(dec_degree, "dec_degree", low=1), as_int(dyn_degree, "dyn_degree", low=1)
    if not float(ridge) >= 0:
        raise ValueError(f"`ridge` must be >= 0, got {ridge!r}")
    s, uu, s1 = training_embeddings(x, u, outputs, delays)
    n_s = s.shape[1]
    if not 1 <= dim <= n_s:
        raise ValueError(f"`dim` must lie in [1, {n_s}] for {n_s} embedded coordinates, got {dim!r}")
    s_rest = np.tile(measured_outputs(x[0, 0], outputs), int(delays) + 1)
    scale = float(np.std(s - s_rest))
    sn = (s - s_rest) / scale
    V = np.linalg.svd(sn, full_matrices=False)[2][:dim].T
    info = {"outputs": outputs, "delays": int(delays), "dim": int(dim), "dec_degree": int(dec_degree),
            "dyn_degree": int(dyn_degree), "ridge": float(ridge), "projection": projection}
    if projection == "orthogonal":
        W = V
        D, dec_exp, dyn_exp, R, Bu = fit_ssm_arrays(s, uu, s1, W, s_rest, scale, dec_degree, dyn_degree, ridge)
    else:
        W, (D, dec_exp, dyn_exp, R, Bu), report = optimal_encoder(
            s, uu, s1, s_rest, scale, V, dec_degree, dyn_degree, ridge, rounds=refine, traj_len=s.shape[0] // x.shape[0])
        info.update(report)
    info.update(meta or {})
    return SSMModel(W, s_rest, scale, D, dec_exp, dyn_exp, R, Bu, dt, x.shape[2], outputs, int(delays), projection,
                    info)


_FIELDS = ("W", "s_rest", "D", "dec_exp", "dyn_exp", "R", "Bu")


def ssm_arrays(model: SSMModel) -> dict:
    """The arrays :func:`gnnmpc_lite.io.save_model` stores for an :class:`SSMModel`."""
    a = {name: getattr(model, name) for name in _FIELDS}
    a.update(scale=np.array(model.scale), dt=np.array(model.dt), n_node=np.array(model.n_node),
             outputs=np.array(model.outputs), delays=np.array(model.delays), projection=np.array(model.projection),
             meta=np.array(json.dumps(model.meta, sort_keys=True)))
    return a


def ssm_from_arrays(a: dict) -> SSMModel:
    """Inverse of :func:`ssm_arrays`."""
    return SSMModel(*(a[name] for name in ("W", "s_rest")), float(a["scale"]), *(a[n] for n in _FIELDS[2:]),
                    float(a["dt"]), a["n_node"].item(), str(a["outputs"]), a["delays"].item(), str(a["projection"]),
                    json.loads(str(a["meta"])))
