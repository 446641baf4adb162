"""A Lamarckian repair operator for redundant tasks (most-precise IK).

When the closing laws constrain fewer quantities than there are unknowns (a face-on-face
task with two 6-joint arms: 5 constrained quantities, 12 joint angles), the feasible set
is a thin manifold and random bit strings almost never land near it.  The repair moves
each new individual onto it: damped Gauss-Newton, batched over the population, on the
nominal (free variables at their means) closing residuals in units of their laws' standard
deviations (for face-on-face, the centroid offset in units of the face size, so that the
faces overlap).  The GA then searches *along* the manifold, where the Monte Carlo
objective ranks solutions by their precision under the free variables' uncertainty.
The repaired values are written back into the genome.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .model import Model


#: Levenberg-Marquardt iterations per repair.  The active set stays large to the end (from
#: uniform random two-arm starts 9 % are within one law scale after 8 iterations, 18 % after
#: 30; in the GA 69 % of repaired individuals end above tol), so the cost is ~ linear in this.
#: Two-arm IK, seeds 0-9 (GA alpha 0.7, n_refine 64, judged on one 4096-sample set): 6 instead
#: of 8 gave mean log posterior -12.50 vs -12.60 (min -12.79 vs -12.90; every MAP beats the 20
#: nominal IK solutions), CPU median 0.49 vs 0.55 s per solve; 4 and 5 were not better (-12.64, -12.63)
ITERATIONS = 6


class NominalRepair:
    """Batched Levenberg-Marquardt projection onto the nominal task manifold."""

    def __init__(self, model: Model, iterations: int = ITERATIONS, fd_step: float = 1e-6, tol: float = 1e-8) -> None:
        self.model = model
        self.iterations = int(iterations)
        self.h = float(fd_step)
        self.tol = float(tol)
        self.lo = np.array([v.bounds[0] for v in model.x_vars])
        self.hi = np.array([v.bounds[1] for v in model.x_vars])
        self.L0 = model.l_moments()[0][None, None, :] if model.dl else np.zeros((1, 1, 0))
        self.calls = 0
        # initial damping (Marquardt-scaled).  Nearly Gauss-Newton (1e-7) converges faster near
        # the manifold but costs the two-arm solve more evaluations in all (measured over 5
        # seeds: 5700 vs 4520 individuals, 30 vs 22 GA steps); 1e-3 as the Broyden path
        self.lam0 = 1e-3

    def residuals(self, X: np.ndarray) -> np.ndarray:
        """Standardised closing residuals at nominal free values.

        Parameters
        ----------
        X : (P, d) array
            Unknowns of P individuals.

        Returns
        -------
        (P, F) array
        """
        return self.model.repair_residuals(X, self.L0)[:, 0, :]

    def jacobian(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Residuals and their Jacobian in the unknowns.

        Analytic through the chains (:meth:`.Model.repair_jacobian`); forward
        differences (``P (d + 1)`` residual rows) when the unknowns enter otherwise.

        Parameters
        ----------
        X : (P, d) array

        Returns
        -------
        r : (P, F) array
        J : (P, F, d) array
        """
        X = np.asarray(X, dtype=float)
        out = self.model.repair_jacobian(X, self.L0)
        if out is not None:
            return out[0][:, 0, :], out[1][:, 0]
        P, d = X.shape
        rs = self.residuals((X[:, None, :] + np.concatenate([np.zeros((1, d)), self.h * np.eye(d)])).reshape(-1, d))
        rs = rs.reshape(P, d + 1, -1)
        return rs[:, 0], np.swapaxes((rs[:, 1:] - rs[:, :1]) / self.h, 1, 2)

    def tangent(self, x: np.ndarray) -> np.ndarray:
        """Orthonormal basis of the directions that keep the residuals (null space).

        Parameters
        ----------
        x : (d,) array

        Returns
        -------
        (d, d - rank) array
            ``d - F`` columns when the F residuals are independent.
        """
        J = self.jacobian(np.asarray(x, dtype=float)[None])[1][0]         # (F, d)
        _, sv, Vt = np.linalg.svd(J)
        rank = int(np.sum(sv > 1e-9 * max(sv.max(), 1e-300)))
        return Vt[rank:].T

    def __call__(self, X: np.ndarray) -> np.ndarray:
        """Project a population onto the nominal task manifold.

        Levenberg-Marquardt with exact Jacobians when the model gives them, else with
        one forward-difference Jacobian and Broyden updates.

        Parameters
        ----------
        X : (P, d) array
            Unknowns of P individuals (not modified).

        Returns
        -------
        (P, d) array
            The repaired unknowns, within the search box.
        """
        X = np.array(X, dtype=float, copy=True)
        if not self.model.has_repair_jacobian():
            return self._broyden(X)
        P, d = X.shape
        lam = np.full(P, self.lam0)
        r, J = self.jacobian(X)
        cost = np.sum(r * r, axis=1)
        for it in range(self.iterations):
            idx = np.flatnonzero(cost > self.tol)
            if len(idx) == 0:
                break
            Xn = np.clip(X[idx] + _lm_step(J[idx], r[idx], lam[idx]), self.lo, self.hi)
            rn, Jn = self.jacobian(Xn)
            cn = np.sum(rn * rn, axis=1)
            better = np.isfinite(cn) & (cn < cost[idx])
            b = idx[better]
            X[b], r[b], J[b], cost[b] = Xn[better], rn[better], Jn[better], cn[better]
            lam[idx] = np.where(better, lam[idx] * 0.3, lam[idx] * 10.0)
            self.calls += 1
        return X

    def _broyden(self, X: np.ndarray) -> np.ndarray:
        """Levenberg-Marquardt on one forward-difference Jacobian and Broyden rank-one updates."""
        P, d = X.shape
        lam = np.full(P, self.lam0)
        r = self.residuals(X)
        cost = np.sum(r * r, axis=1)
        active = cost > self.tol
        J = None
        for it in range(self.iterations):
            idx = np.flatnonzero(active)
            if len(idx) == 0:
                break
            Xa = X[idx]
            if J is None:
                # forward differences once; Broyden rank-one updates afterwards (one residual
                # evaluation per iteration instead of d + 1)
                J = np.zeros((P, r.shape[1], d))
                J[idx] = self.jacobian(Xa)[1]                                          # (P, F, d)
            Ja = J[idx]
            Xn = np.clip(Xa + _lm_step(Ja, r[idx], lam[idx]), self.lo, self.hi)
            rn = self.residuals(Xn)
            cn = np.sum(rn * rn, axis=1)
            dx = Xn - Xa
            ok = np.isfinite(cn) & (np.sum(dx * dx, axis=1) > 0)
            upd = ((rn - r[idx]) - (Ja @ dx[..., None])[..., 0])[:, :, None] * dx[:, None, :] / \
                np.maximum(np.sum(dx * dx, axis=1), 1e-300)[:, None, None]
            J[idx] = Ja + np.where(ok[:, None, None], upd, 0.0)
            better = np.isfinite(cn) & (cn < cost[idx])
            b = idx[better]
            X[b], r[b], cost[b] = Xn[better], rn[better], cn[better]
            lam[idx] = np.where(better, lam[idx] * 0.3, lam[idx] * 10.0)
            active = cost > self.tol
            self.calls += 1
        return X


def _lm_step(J: np.ndarray, r: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """Levenberg-Marquardt steps (Marquardt's diagonal scaling) of a batch: J (P, F, d), r (P, F), lam (P,).

    The step solves ``(J^T J + lam D) s = -J^T r`` with ``D = diag(J^T J) + 1e-9``.  With
    fewer residuals than unknowns (a redundant task: F = 5, d = 12) it is solved in its
    dual form, ``s = -D^-1/2 K^T (K K^T + lam I)^-1 r`` with ``K = J D^-1/2`` (the same
    step: F x F systems instead of d x d).
    """
    P, F, d = J.shape
    Dg = np.einsum("pfi,pfi->pi", J, J) + 1e-9                           # (P, d)
    try:
        if F < d:
            K = J / np.sqrt(Dg)[:, None, :]
            A = K @ np.swapaxes(K, 1, 2) + lam[:, None, None] * np.eye(F)
            y = np.linalg.solve(A, r[..., None])                            # (P, F, 1)
            return -(np.swapaxes(K, 1, 2) @ y)[..., 0] / np.sqrt(Dg)
        JtJ = np.swapaxes(J, 1, 2) @ J
        g = (np.swapaxes(J, 1, 2) @ r[..., None])[..., 0]
        return -np.linalg.solve(JtJ + lam[:, None, None] * (Dg[:, :, None] * np.eye(d)), g[..., None])[..., 0]
    except np.linalg.LinAlgError:
        JtJ = np.swapaxes(J, 1, 2) @ J
        g = (np.swapaxes(J, 1, 2) @ r[..., None])[..., 0]
        A = JtJ + lam[:, None, None] * (Dg[:, :, None] * np.eye(d))
        return -np.stack([np.linalg.lstsq(a, gg, rcond=None)[0] for a, gg in zip(A, g)])
