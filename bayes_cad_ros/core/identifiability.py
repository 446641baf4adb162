"""Identifiability of the unknowns at the MAP: which directions the data determine.

The closing laws (contact distances, ...) are linearised at the MAP ``x`` with the free
variables at their prior means: ``f(x + dx, m + dl) ~ f0 + J dx + J_L dl``.  The free
variables' spread and the laws' own widths make the measurement noise
``S = J_L Sigma_L J_L^T + diag(sd^2)``.  In *prior-scaled* coordinates ``u = D^-1 dx``
(``D`` the prior standard deviations) the whitened Jacobian is
``Jt = S^(-1/2) J D`` and its SVD ``Jt = U diag(s) V^T`` says everything: along the right
singular vector ``v_k`` the data carry information ``s_k^2`` against the prior's 1, so in
the linear-Gaussian approximation the posterior std along ``v_k`` is
``1 / sqrt(1 + s_k^2)`` of the prior's.  A direction is *weak* (the data do not
determine it) when ``s_k < 1``: the prior tells more than the data.

Reported, as in the robot-calibration literature: the singular values, the condition
number ``s_max / s_min``, and the observability index O1 of Menq and Borm
(``(s_1 ... s_n)^(1/n) / sqrt(m)`` for ``m`` measurements).  With a posterior covariance
(from the solver's samples) the measured posterior/prior std ratio along each direction
is given beside the predicted one.
"""

from typing import TYPE_CHECKING, Any, Optional, Sequence, Tuple

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from .model import Model


def _parameter_rows(names: Sequence[str], D: np.ndarray, post: Optional[np.ndarray]) -> list:
    """Per-unknown prior std and (when a posterior is given) posterior-to-prior std ratio."""
    rows = []
    for j, name in enumerate(names):
        row = {"name": name, "prior_std": float(D[j])}
        if post is not None:
            row["posterior_to_prior_std"] = float(np.sqrt(max(post[j, j], 0.0)))
        rows.append(row)
    return rows


def analyse(J: ArrayLike, prior_std: ArrayLike, names: Sequence[str], noise_cov: Optional[ArrayLike] = None,
            posterior_cov: Optional[ArrayLike] = None, weak_below: float = 1.0, min_weight: float = 0.05,
            rank_tol: float = 1e-8) -> dict:
    """Return the identifiability report of a measurement Jacobian.

    Parameters
    ----------
    J : array (m, n)
        Jacobian of the m measurements in the n unknowns (unscaled).
    prior_std : array (n,)
        Prior standard deviations of the unknowns.
    names : list of n str
        Names of the unknowns.
    noise_cov : array (m, m) or (m,), optional
        Measurement noise covariance (or variances); identity when omitted.
    posterior_cov : array (n, n), optional
        Posterior covariance of the unknowns, for the measured std ratios.
    weak_below : float
        Singular values below this are weak directions.
    min_weight : float
        Parameters with a squared component at least this are listed as involved.
    rank_tol : float
        Singular values below ``rank_tol * s_max`` count as zero (an exact symmetry seen
        through finite differences): the condition number is then infinite and O1 zero.

    Returns
    -------
    dict
        ``singular_values`` (n, descending), ``rank``, ``condition_number``, ``observability_index_o1``,
        ``directions`` (all, with predicted and measured ratios), ``weak_directions``,
        ``parameters`` (per-unknown posterior/prior std ratios), ``measurements``.
    """
    J = np.atleast_2d(np.asarray(J, dtype=float))
    m, n = J.shape
    D = np.asarray(prior_std, dtype=float)
    Jt = _whiten(J, noise_cov) * D[None, :]
    _, s, Vt = np.linalg.svd(Jt, full_matrices=True)
    s = np.concatenate([s, np.zeros(n - len(s))])[:n]
    tiny = max(rank_tol * s[0], np.finfo(float).tiny)
    rank = int(np.sum(s > tiny))
    cond = float(s[0] / s[-1]) if rank == n else float("inf")
    o1 = float(np.exp(np.mean(np.log(s))) / np.sqrt(m)) if rank == n else 0.0
    post = None
    if posterior_cov is not None:
        post = np.asarray(posterior_cov, dtype=float) / np.outer(D, D)
    directions = []
    for k in range(n):
        v = Vt[k] * (1.0 if Vt[k][np.argmax(np.abs(Vt[k]))] > 0 else -1.0)
        d = _direction(k, v, s[k], names, post, min_weight)
        d["weak"] = bool(s[k] < weak_below)
        directions.append(d)
    weak = [d for d in directions if d["weak"]]
    params = _parameter_rows(names, D, post)
    return {"singular_values": [float(v) for v in s], "rank": rank, "condition_number": cond, "observability_index_o1": o1,
            "measurements": int(m), "weak_below": float(weak_below), "directions": directions,
            "weak_directions": weak, "parameters": params,
            "scaling": "prior-scaled unknowns, measurements whitened by their noise (laws and free variables)"}


def _whiten(J: np.ndarray, noise_cov: Optional[ArrayLike]) -> np.ndarray:
    if noise_cov is None:
        return J
    S = np.asarray(noise_cov, dtype=float)
    if S.ndim == 1:
        return J / np.sqrt(S)[:, None]
    L = np.linalg.cholesky(0.5 * (S + S.T))
    return np.linalg.solve(L, J)


def _direction(k: int, v: np.ndarray, s: float, names: Sequence[str], post: Optional[np.ndarray],
               min_weight: float) -> dict[str, Any]:
    """One right singular direction: involved parameters, predicted and measured std ratios."""
    w = v * v
    order = np.argsort(-w)
    involved = [{"name": names[j], "weight": float(w[j]), "component": float(v[j])}
                for j in order if w[j] >= min_weight]
    predicted = float(1.0 / np.sqrt(1.0 + s * s))
    d = {"index": int(k), "singular_value": float(s), "parameters": involved,
         "predicted_posterior_to_prior_std": predicted}
    label = " + ".join(f"{p['name']} ({p['weight']:.2f})" for p in involved)
    if post is not None:
        d["posterior_to_prior_std"] = float(np.sqrt(max(v @ post @ v, 0.0)))
    ratio = d.get("posterior_to_prior_std", predicted)
    d["message"] = (f"direction {k} [{label}] is not determined by the data (singular value {s:.3g}): "
                    f"posterior/prior std {ratio:.2f}, its interval is about its prior")
    return d


def measurement_jacobian(model: "Model", x: ArrayLike, rel_step: float = 1e-3) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linearise the closing laws of a compiled model at the unknowns ``x``, free variables at their means.

    Parameters
    ----------
    model : :class:`~.model.Model`
    x : array (dx,)
    rel_step : float
        Central-difference steps as a fraction of each variable's prior std.

    Returns
    -------
    J : array (F, dx)
        Jacobian of the F features (contact distances, ...) in the unknowns.
    JL : array (F, dl)
        Jacobian in the free variables.
    noise_sd : array (F,)
        Standard deviations of the features' laws.
    """
    x = np.asarray(x, dtype=float)
    dx, dl = model.dx, model.dl
    hx = rel_step * np.array([np.sqrt(float(v.prior.moments()[1])) for v in model.x_vars])
    m0, var0 = model.l_moments() if dl else (np.zeros(0), np.zeros(0))
    steps = np.concatenate([np.zeros((1, dx)), np.diag(hx), -np.diag(hx)])
    f, laws = model.gauss_features(x[None] + steps, m0[None, None, :], 0.0)
    if f is None:
        raise ValueError("the model has no closing laws to linearise")
    f = f[:, 0, :]
    J = ((f[1:1 + dx] - f[1 + dx:]) / (2 * hx[:, None])).T
    JL = np.zeros((J.shape[0], dl))
    if dl:
        hl = rel_step * np.sqrt(np.where(var0 > 0, var0, 1.0))
        Ls = m0[None, :] + np.concatenate([np.diag(hl), -np.diag(hl)])
        fl, _ = model.gauss_features(x[None], Ls[None], 0.0)
        fl = np.broadcast_to(fl, (1, 2 * dl, fl.shape[-1]))[0]
        JL = ((fl[:dl] - fl[dl:]) / (2 * hl[:, None])).T
    sd = np.concatenate([np.broadcast_to(np.asarray(law.gaussian_approx(0.0)[1], dtype=float), (b - a,))
                         for a, b, law in laws])
    return J, JL, sd


def identifiability(model: "Model", x: ArrayLike, posterior_cov: Optional[ArrayLike] = None, weak_below: float = 1.0,
                    min_weight: float = 0.05) -> dict:
    """Return the identifiability report of a compiled model at the MAP ``x`` (see :func:`analyse`).

    The measurement noise is ``J_L Sigma_L J_L^T + diag(sd^2)``: the free variables (e.g.
    datum centres known to a tolerance) count as noise shared by the contacts on them.

    Parameters
    ----------
    model : :class:`~.model.Model`
    x : array_like (dx,)
        The MAP.
    posterior_cov : array_like (dx, dx), optional
        Posterior covariance (from the solver's samples), for the measured std ratios.
    weak_below, min_weight : float
        As in :func:`analyse`.

    Returns
    -------
    dict
        The report of :func:`analyse`.
    """
    J, JL, sd = measurement_jacobian(model, x)
    var0 = model.l_moments()[1] if model.dl else np.zeros(0)
    S = (JL * var0) @ JL.T + np.diag(sd ** 2)
    prior_std = np.array([np.sqrt(float(v.prior.moments()[1])) for v in model.x_vars])
    return analyse(J, prior_std, model.x_names, noise_cov=S, posterior_cov=posterior_cov, weak_below=weak_below,
                   min_weight=min_weight)
