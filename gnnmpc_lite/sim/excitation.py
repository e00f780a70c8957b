r"""Seeded excitation signals for data collection, inside the input box :math:`[u_{\min}, u_{\max}]`.

Both return time-major arrays ``(T, nu)``: row ``k`` is the input held during :math:`[k\,dt, (k+1)\,dt)`.
"""

from __future__ import annotations

import numpy as np

from .._checks import as_float_array

__all__ = ["RW_KNOT", "excitation_signal", "quasi_periodic", "random_walk"]

RW_KNOT = 10  # control steps between random-walk knots of `excitation_signal`


def _box(u_min, u_max) -> tuple[np.ndarray, np.ndarray]:
    lo = np.atleast_1d(as_float_array(u_min, "u_min"))
    hi = np.atleast_1d(as_float_array(u_max, "u_max"))
    if lo.ndim != 1 or lo.shape != hi.shape:
        raise ValueError(f"`u_min` and `u_max` must be 1-D of equal shape (nu,), got {lo.shape} and {hi.shape}")
    if np.any(hi <= lo):
        j = int(np.flatnonzero(hi <= lo)[0])
        raise ValueError(f"`u_max` must exceed `u_min` entrywise, got u_min[{j}]={lo[j]} >= u_max[{j}]={hi[j]}")
    return lo, hi


def _length(T, dt) -> tuple[int, float]:
    if isinstance(T, bool) or not isinstance(T, (int, np.integer)) or T < 1:
        raise ValueError(f"`T` must be an int >= 1 (number of steps), got {T!r}")
    dt = float(as_float_array(dt, "dt", ()))
    if dt <= 0:
        raise ValueError(f"`dt` must be > 0, got {dt}")
    return int(T), dt


def quasi_periodic(T: int, dt: float, u_min, u_max, seed=None, *, n_sines: int = 4,
                   freq_range: tuple[float, float] = (0.05, 1.5), amplitude: float = 0.9,
                   frequencies=None, return_components: bool = False):
    r"""Sums of sines with random amplitudes, frequencies and phases, one independent sum per input.

    .. math::
        u_j(t_k) = m_j + \alpha\, h_j \sum_{l=1}^{L} w_{jl} \sin(2\pi f_{jl} t_k + \varphi_{jl}),
        \qquad t_k = k\,dt,

    with centre :math:`m = (u_{\min} + u_{\max})/2`, half range :math:`h = (u_{\max} - u_{\min})/2`,
    weights :math:`w_{jl} = \tilde w_{jl} / \sum_l \tilde w_{jl}`, :math:`\tilde w \sim U(0.2, 1)`, so
    :math:`|u_j - m_j| \le \alpha h_j` and the box holds for :math:`\alpha \le 1`; frequencies
    :math:`f \sim` log-uniform on ``freq_range`` (Hz), phases :math:`\varphi \sim U(0, 2\pi)`.

    Parameters
    ----------
    T : int
        Number of steps.
    dt : float
        Step (s).
    u_min, u_max : array_like, shape (nu,)
        Input box.
    seed : int, numpy.random.Generator or None
        Source of randomness.
    n_sines : int
        Sines per input ``L``.
    freq_range : (float, float)
        Frequency band (Hz); keep the top below the Nyquist frequency ``1 / (2 dt)``.
    amplitude : float
        ``alpha`` in (0, 1].
    frequencies : array_like, shape (nu, L), optional
        Fixed frequencies (Hz) instead of random ones.
    return_components : bool
        Also return ``dict(frequencies=(nu, L), weights=(nu, L), phases=(nu, L))``.

    Returns
    -------
    u : ndarray, shape (T, nu)
    """
    T, dt = _length(T, dt)
    lo, hi = _box(u_min, u_max)
    rng = np.random.default_rng(seed)
    if isinstance(n_sines, bool) or not isinstance(n_sines, (int, np.integer)) or n_sines < 1:
        raise ValueError(f"`n_sines` must be an int >= 1, got {n_sines!r}")
    if not 0 < amplitude <= 1:
        raise ValueError(f"`amplitude` must lie in (0, 1], got {amplitude}")
    nu = lo.size
    if frequencies is None:
        f_lo, f_hi = (float(v) for v in freq_range)
        if not 0 < f_lo <= f_hi:
            raise ValueError(f"`freq_range` must satisfy 0 < low <= high, got {freq_range}")
        if f_hi >= 0.5 / dt:
            raise ValueError(f"`freq_range` must stay below the Nyquist frequency {0.5 / dt} Hz, got {freq_range}")
        freq = np.exp(rng.uniform(np.log(f_lo), np.log(f_hi), size=(nu, n_sines)))
    else:
        freq = as_float_array(frequencies, "frequencies", (nu, n_sines))
    w = rng.uniform(0.2, 1.0, size=(nu, n_sines))
    w /= w.sum(axis=1, keepdims=True)
    phase = rng.uniform(0.0, 2 * np.pi, size=(nu, n_sines))
    t = np.arange(T)[:, None, None] * dt
    wave = np.sum(w * np.sin(2 * np.pi * freq * t + phase), axis=2)
    u = np.clip(0.5 * (lo + hi) + amplitude * 0.5 * (hi - lo) * wave, lo, hi)  # clip: rounding only
    if return_components:
        return u, {"frequencies": freq, "weights": w, "phases": phase}
    return u


def random_walk(T: int, dt: float, u_min, u_max, seed=None, *, step_std: float = 0.03, start=None):
    r"""A random walk reflected at the box faces.

    .. math::
        y_{k+1} = y_k + \sigma\,(u_{\max} - u_{\min}) \odot \xi_k,\quad \xi_k \sim \mathcal N(0, I),
        \qquad u_k = \mathcal R(y_k),

    where :math:`\mathcal R` folds each coordinate into :math:`[a, b]` like a mirror,
    :math:`\mathcal R(y) = a + w - |((y - a) \bmod 2w) - w|`, :math:`w = b - a` (a reflected walk).
    ``dt`` does not enter the formula (``step_std`` is per step); it is taken for a uniform signature.

    Parameters
    ----------
    T : int
        Number of steps.
    dt : float
        Step (s).
    u_min, u_max : array_like, shape (nu,)
        Input box.
    seed : int, numpy.random.Generator or None
        Source of randomness.
    step_std : float
        Std of one step as a fraction ``sigma`` of the range.
    start : array_like, shape (nu,), optional
        :math:`u_0`; default the box centre.

    Returns
    -------
    u : ndarray, shape (T, nu)
    """
    T, _ = _length(T, dt)
    lo, hi = _box(u_min, u_max)
    rng = np.random.default_rng(seed)
    if not step_std > 0:
        raise ValueError(f"`step_std` must be > 0, got {step_std}")
    y0 = 0.5 * (lo + hi) if start is None else as_float_array(start, "start", (lo.size,))
    if np.any(y0 < lo) or np.any(y0 > hi):
        raise ValueError(f"`start` must lie in [u_min, u_max], got {np.asarray(y0).tolist()}")
    steps = rng.normal(size=(T - 1, lo.size)) * step_std * (hi - lo)
    y = np.concatenate([y0[None], y0 + np.cumsum(steps, axis=0)], axis=0)
    w = hi - lo
    folded = np.clip(lo + w - np.abs(np.mod(y - lo, 2 * w) - w), lo, hi)
    return np.where((y >= lo) & (y <= hi), y, folded)  # exact where no wall was hit


def excitation_signal(kind: str, dt: float, u_min, u_max):
    """The signal callable ``(steps, rng) -> (steps, nu)`` of ``gnnmpc_lite.data.collect`` for an excitation kind.

    ``mixed`` draws random walk or quasi-periodic with equal probability per trajectory (from its own seed).
    The random walk takes a step every ``RW_KNOT`` control steps (std 8 % of the range per knot) and is linearly
    interpolated in between: a walk with a fresh step every 10 ms excites the fast tendon and disc modes that
    no controller input contains, and a one-step model spends its capacity on them.
    """
    def signal(steps, rng):
        k = kind if kind != "mixed" else ("random_walk" if rng.random() < 0.5 else "quasi_periodic")
        if k == "quasi_periodic":
            return quasi_periodic(steps, dt, u_min, u_max, rng)
        n_knots = steps // RW_KNOT + 2
        knots = random_walk(n_knots, dt * RW_KNOT, u_min, u_max, rng, step_std=0.08)
        t = np.arange(steps) / RW_KNOT
        return np.stack([np.interp(t, np.arange(n_knots), knots[:, j]) for j in range(knots.shape[1])], axis=1)

    return signal
