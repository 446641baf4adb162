"""Posterior samplers for many-facet truncated posteriors: (linear) elliptical slice sampling.

With many contacts the posterior of the free variables (the arm's joint zeros, shared by
every contact) and of the unknowns is a Gaussian-like density cut by one half-space per
contact (the non-overlap side of each half-Gaussian law).  Importance sampling from a
Gaussian proposal collapses there (measured: ESS ~3 of 64 at 1000 contacts), because the
truncated posterior is thin and nearly flat-topped in the directions the facets bound.

Elliptical slice sampling (Murray, Adams & MacKay 2010) writes the target as
``N(theta; m, S) h(theta)`` for a reference Gaussian ``N(m, S)`` and moves along the
ellipse ``m + (theta - m) cos(phi) + nu sin(phi)`` through the current state
(``nu ~ N(0, S)``), sampling ``phi`` on the slice of ``h`` by shrinking a bracket: it is
rejection-free and exact for any ``h``, and needs no step size.  When ``h`` carries
linear constraints ``A theta + b >= 0`` (hard zeros of the target), the feasible arcs of the
ellipse are computed in closed form and ``phi`` is drawn on them only: the linear
elliptical slice sampler of Gessner, Kanjilal & Hennig (2020), exact for linearly
constrained Gaussians and, with a smooth remainder, a slice sampler on the compressed
feasible circle.

All functions are batched over independent chains (C, d) and take an explicit ``rng``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Optional, Sequence

import numpy as np

TWO_PI = 2.0 * math.pi
#: the adapted angle bracket (window "auto"): this many times the median accepted share of the burn-in
WINDOW_FACTOR = 4.0
#: moves accepting less than this share of their proposals in the burn-in are not run afterwards
MIN_MOVE_ACCEPTANCE = 0.2

LogDensity = Callable[[np.ndarray], np.ndarray]
Move = Callable[[np.ndarray, np.ndarray, np.random.Generator], tuple[np.ndarray, np.ndarray, int]]


def feasible_arcs(f: np.ndarray, nu: np.ndarray, A: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Feasible arcs of ellipses ``f cos(phi) + nu sin(phi)`` under ``A theta + c >= 0``.

    Parameters
    ----------
    f, nu : (C, d) arrays
        The ellipses' two axes, centred on the reference mean (``phi = 0`` is the current
        state ``f``, assumed feasible).
    A : (K, d) array
        Constraint normals.
    c : (K,) array
        Offsets, with the reference mean folded in (``A m + b``).

    Returns
    -------
    ends : (C, K + 1) array
        Right ends of the feasible intervals of ``[0, 2 pi]`` in increasing order.
    lengths : (C, K + 1) array
        Their lengths (zero for empty ones); they add up to the feasible measure.

    Notes
    -----
    Constraint ``k`` reads ``R cos(phi - psi) >= -c_k`` with ``R = |(a.f, a.nu)|``; it fails
    on the arc ``(psi + alpha, psi + 2 pi - alpha)``, ``alpha = arccos(-c_k / R)``, which does
    not contain 0 because the current state is feasible.  The union of failing arcs is
    merged by sorting their starts and a running maximum of their ends.
    """
    p = f @ A.T                                                   # (C, K)
    q = nu @ A.T
    R = np.hypot(p, q)
    active = R > np.maximum(c, 0.0)[None, :] * (1.0 + 1e-12)      # else never violated
    with np.errstate(invalid="ignore", divide="ignore"):
        alpha = np.arccos(np.clip(-c[None, :] / np.where(active, R, 1.0), -1.0, 1.0))
    psi = np.arctan2(q, p)
    start = np.mod(psi + alpha, TWO_PI)
    stop = np.minimum(start + TWO_PI - 2.0 * alpha, TWO_PI)
    start = np.where(active, start, TWO_PI)
    stop = np.where(active, stop, TWO_PI)
    order = np.argsort(start, axis=1)
    start = np.take_along_axis(start, order, axis=1)
    stop = np.maximum.accumulate(np.take_along_axis(stop, order, axis=1), axis=1)
    C = f.shape[0]
    lefts = np.concatenate([np.zeros((C, 1)), stop], axis=1)      # feasible gaps between failing arcs
    ends = np.concatenate([start, np.full((C, 1), TWO_PI)], axis=1)
    return ends, np.maximum(ends - lefts, 0.0)


def _arc_angle(s: np.ndarray, ends: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Map compressed positions ``s`` in ``[0, total)`` (C,) to angles on the feasible arcs."""
    cum = np.cumsum(lengths, axis=1)
    k = np.minimum(np.sum(cum <= s[:, None], axis=1), lengths.shape[1] - 1)
    rows = np.arange(len(s))
    return ends[rows, k] - (cum[rows, k] - s)


@dataclass
class SliceChains:
    """Output of :func:`elliptical_slice`.

    Attributes
    ----------
    samples : (n_iter, C, d) array
        The chains' states after each iteration (burn-in dropped).
    log_density : (n_iter, C) array
        The target's log density at those states.
    evaluations : int
        Target evaluations (points), including burn-in.
    stuck : int
        Chain-iterations whose bracket shrank ``max_shrink`` times without an acceptance
        (the chain then stays put; a high count means a poor reference).
    window : float
        The angle bracket's width used for the kept iterations (share of the feasible measure).
    ess : (d,) array
        Effective sample size of each coordinate over all chains (:func:`effective_sample_size`).
    """

    samples: np.ndarray
    log_density: np.ndarray
    evaluations: int
    stuck: int
    ess: np.ndarray = field(default_factory=lambda: np.zeros(0))
    window: float = 1.0


def elliptical_slice(log_density: LogDensity, x0: np.ndarray, mean: np.ndarray, chol: np.ndarray,
                     rng: np.random.Generator, n_iter: int, burn: int = 0, A: Optional[np.ndarray] = None,
                     b: Optional[np.ndarray] = None, max_shrink: int = 40, moves: Sequence[Move] = (), window: float = 1.0,
                     min_ess: float = 0.0, max_iter: Optional[int] = None, ess_coords: Optional[np.ndarray] = None,
                     settle: int = 0) -> SliceChains:
    """Run C elliptical slice chains on ``log_density`` with reference ``N(mean, chol chol^T)``.

    Parameters
    ----------
    log_density : callable
        ``(M, d) -> (M,)`` log target density up to a constant (``-inf`` outside its support).
    x0 : (C, d) array
        Feasible starting states (finite log density, and ``A x0 + b >= 0``).
    mean : (d,) array
        Reference mean.
    chol : (d, d) array
        Lower Cholesky factor of the reference covariance.
    rng : numpy.random.Generator
    n_iter, burn : int
        Iterations kept; iterations run first and dropped.
    A, b : (K, d), (K,) arrays, optional
        Linear constraints ``A theta + b >= 0`` where the target is zero outside: the angle is
        drawn on the ellipse's feasible arcs only (linear elliptical slice sampling).
    max_shrink : int
        Bracket shrinkages per iteration before a chain stays put.
    moves : sequence of callables
        Further target-invariant moves run after each slice step,
        ``move(x (C, d), log_density (C,), rng) -> (x, log_density, evaluations)``
        (e.g. :class:`ShearMove`); dropped if under their ``min_acceptance`` (or ``MIN_MOVE_ACCEPTANCE``) in the burn-in.
    window : float
        Width of the angle bracket as a share of the ellipse's feasible measure (1: the whole
        ellipse).  A fixed-width bracket placed uniformly at random around the state, then
        shrunk, is a valid slice sampler for any width (Neal 2003, section 4).  Negative: the
        whole ellipse in the burn-in, then ``WINDOW_FACTOR`` x its median accepted share.
    min_ess, max_iter, ess_coords : float, int, index array
        After ``n_iter`` kept iterations, go on in blocks of ``n_iter // 2`` while the smallest
        effective sample size over ``ess_coords`` (default all) is below ``min_ess``, up to
        ``max_iter`` kept iterations in all.
    settle : int
        Further burn-in iterations with the kept ones' bracket and moves (starts forgotten where mixing is slow).

    Returns
    -------
    SliceChains
    """
    x = np.array(x0, dtype=float, copy=True)
    C, d = x.shape
    mean = np.asarray(mean, dtype=float)
    Linv = np.linalg.solve(chol, np.eye(d))
    ref = lambda th: -0.5 * np.sum(((th - mean) @ Linv.T) ** 2, axis=1)   # noqa: E731
    ll = log_density(x) - ref(x)
    if not np.all(np.isfinite(ll)):
        raise ValueError("elliptical_slice: every starting state must have a finite log density")
    A = None if A is None else np.asarray(A, dtype=float)
    c = None if A is None else np.asarray(b, dtype=float) + A @ mean
    run = _Run(log_density, ref, mean, chol, rng, A, c, max_shrink, moves, C)
    x, ll, w = run.burn_in(x, ll, burn, window, settle)
    out, out_lp = run.sample(x, ll, w, n_iter, max(n_iter, max_iter or n_iter), min_ess,
                             slice(None) if ess_coords is None else ess_coords)
    return SliceChains(out, out_lp, run.evals, run.stuck, effective_sample_size(out), w)


def _acceptance(move: Move) -> float:
    """Return the acceptance rate so far of a move that counts them (others: 1)."""
    proposed = getattr(move, "proposed", 0)
    return float(getattr(move, "accepted", 0)) / proposed if proposed else 1.0


class _Run:
    """State shared by the iterations of :func:`elliptical_slice` (evaluation and stuck counts)."""

    def __init__(self, log_density: LogDensity, ref: LogDensity, mean: np.ndarray, chol: np.ndarray,
                 rng: np.random.Generator, A: Optional[np.ndarray], c: Optional[np.ndarray], max_shrink: int,
                 moves: Sequence[Move], C: int) -> None:
        self.args = (log_density, ref, mean, chol, rng, A, c, max_shrink)
        self.ref, self.rng, self.moves = ref, rng, moves
        self.evals, self.stuck = C, 0

    def burn_in(self, x: np.ndarray, ll: np.ndarray, burn: int, window: float,
                settle: int = 0) -> tuple[np.ndarray, np.ndarray, float]:
        """Burn-in iterations, then ``settle`` with the kept ones' bracket (adapted if ``window < 0``) and moves.

        Returns the state and that bracket width.
        """
        w = 1.0 if window < 0 else float(window)
        shares: list[np.ndarray] = []
        for _ in range(burn):
            x, ll, _, share = self.iterate(x, ll, w)
            shares.append(share)
        if window < 0:
            acc = np.concatenate(shares) if shares else np.zeros(0)
            acc = acc[np.isfinite(acc)]
            w = float(np.clip(WINDOW_FACTOR * np.median(acc), 0.02, 1.0)) if len(acc) else 1.0
        if burn and self.moves:
            # moves that accepted almost nothing in the burn-in cost an evaluation each without
            # mixing: dropped for the kept iterations (a choice made before them, then fixed)
            self.moves = [mv for mv in self.moves
                          if _acceptance(mv) >= getattr(mv, "min_acceptance", MIN_MOVE_ACCEPTANCE)]
        for _ in range(settle):
            x, ll, _, _ = self.iterate(x, ll, w)
        return x, ll, w

    def sample(self, x: np.ndarray, ll: np.ndarray, window: float, n_iter: int, limit: int, min_ess: float,
               cols: Any) -> tuple[np.ndarray, np.ndarray]:
        """Kept iterations: ``n_iter``, then blocks of ``n_iter // 2`` while the ESS over ``cols`` < ``min_ess``."""
        out: list[np.ndarray] = []
        out_lp: list[np.ndarray] = []
        while True:
            block = n_iter if not out else max(1, n_iter // 2)
            for _ in range(min(block, limit - len(out))):
                x, ll, lp, _ = self.iterate(x, ll, window)
                out.append(x.copy())
                out_lp.append(lp.copy())
            if len(out) >= limit or np.min(effective_sample_size(np.array(out))[cols]) >= min_ess:
                return np.array(out), np.array(out_lp)

    def iterate(self, x: np.ndarray, ll: np.ndarray, window: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One slice step and the moves; returns (x, ll, log density, accepted bracket shares)."""
        n_ev, n_stuck, share = _slice_step(x, ll, *self.args, window=window)
        self.evals += n_ev
        self.stuck += n_stuck
        lp = ll + self.ref(x)
        for move in self.moves:
            x, lp, n = move(x, lp, self.rng)
            self.evals += n
        return x, lp - self.ref(x), lp, share


def _slice_step(x: np.ndarray, ll: np.ndarray, log_density: LogDensity, ref: LogDensity, mean: np.ndarray,
                chol: np.ndarray, rng: np.random.Generator, A: Optional[np.ndarray], c: Optional[np.ndarray],
                max_shrink: int, window: float = 1.0) -> tuple[int, int, np.ndarray]:
    """One elliptical slice update of every chain, in place on x (C, d) and ll (C,).

    Returns (evaluations, chains left where they were after ``max_shrink`` shrinkages, the
    accepted positions |s| as shares of each ellipse's feasible measure (nan: stuck)).
    """
    C, d = x.shape
    nu = rng.standard_normal((C, d)) @ chol.T
    f = x - mean
    log_y = ll + np.log(rng.random(C))
    if A is None or c is None:
        ends = np.full((C, 1), TWO_PI)
        lengths = ends.copy()
    else:
        ends, lengths = feasible_arcs(f, nu, A, c)
    total = lengths.sum(axis=1)
    if window >= 1.0:
        s = rng.random(C) * total
        lo, hi = s - total, s.copy()
    else:
        # a bracket of width window x total placed uniformly around the current state (0)
        width = window * total
        lo = -rng.random(C) * width
        hi = lo + width
        s = lo + rng.random(C) * width
    share = np.full(C, np.nan)
    todo = np.arange(C)
    evals = 0
    for _ in range(max_shrink):
        phi = _arc_angle(np.mod(s[todo], total[todo]), ends[todo], lengths[todo])
        cand = mean + f[todo] * np.cos(phi)[:, None] + nu[todo] * np.sin(phi)[:, None]
        ll_c = log_density(cand) - ref(cand)
        evals += len(todo)
        ok = np.isfinite(ll_c) & (ll_c > log_y[todo])
        acc = todo[ok]
        x[acc], ll[acc] = cand[ok], ll_c[ok]
        # position on the ellipse (|s| or total - |s|, the shorter way round) as a share of it
        a = np.abs(s[acc]) / total[acc]
        share[acc] = np.minimum(a, 1.0 - a) if window >= 1.0 else a
        rej = todo[~ok]
        neg = s[rej] < 0.0
        lo[rej[neg]] = s[rej[neg]]
        hi[rej[~neg]] = s[rej[~neg]]
        s[rej] = lo[rej] + rng.random(len(rej)) * (hi[rej] - lo[rej])
        todo = rej
        if len(todo) == 0:
            break
    return evals, len(todo), share


def effective_sample_size(chains: np.ndarray) -> np.ndarray:
    """Multi-chain effective sample size per coordinate (Geyer's initial monotone sequence).

    Parameters
    ----------
    chains : (n, C, d) array
        ``n`` iterations of ``C`` chains.

    Returns
    -------
    (d,) array
        ``n C / tau`` with ``tau = 1 + 2 sum rho_t`` the integrated autocorrelation time,
        from autocovariances averaged over chains and the between-chain variance (the
        split-free form of Gelman et al.'s ``ess_bulk`` without rank normalisation).
    """
    x = np.asarray(chains, dtype=float)
    n, C, d = x.shape
    if n < 4:
        return np.full(d, float(n * C))
    xc = x - x.mean(axis=0)
    size = 1 << int(math.ceil(math.log2(2 * n)))
    F = np.fft.rfft(xc, n=size, axis=0)
    acov = np.fft.irfft(F * np.conj(F), n=size, axis=0)[:n] / n        # (n, C, d)
    w = (acov[0] * n / (n - 1)).mean(axis=0)                            # within-chain variance
    var_plus = w * (n - 1) / n + (x.mean(axis=0).var(axis=0, ddof=1) if C > 1 else 0.0)
    rho = 1.0 - (w - acov.mean(axis=1)) / np.where(var_plus > 0, var_plus, 1.0)   # (n, d)
    rho[0] = 1.0
    out = np.empty(d)
    for j in range(d):
        pairs = rho[:n - n % 2, j].reshape(-1, 2).sum(axis=1)            # Geyer: sums of pairs
        pos = np.flatnonzero(pairs <= 0.0)
        pairs = pairs[:pos[0]] if len(pos) else pairs
        pairs = np.minimum.accumulate(pairs) if len(pairs) else pairs
        tau = -1.0 + 2.0 * float(np.sum(pairs)) if len(pairs) else 1.0
        out[j] = n * C / max(tau, 1.0 / math.log10(max(n * C, 10)))
    return out


class ShearMove:
    """Metropolis move along a curved ridge: shift ``t`` and the other coordinates along a curve.

    The state's coordinate along ``direction`` is ``t = direction . (theta - origin)``; the
    move proposes ``t' = t + tau`` (``tau ~ N(0, step^2)``) and shifts the state by
    ``direction tau + g(t') - g(t)``, where ``g`` (values orthogonal to ``direction``) is a
    fixed curve such as the conditional mean of the other coordinates along the ridge.  The
    map is a shear (unit Jacobian) and its own inverse with ``-tau``, so accepting with
    probability ``min(1, pi(theta') / pi(theta))`` leaves the target ``pi`` invariant however
    poor ``g`` is; a good ``g`` makes long moves along a curved, narrow ridge acceptable
    where straight moves (and a fixed Gaussian's ellipses) would leave its thin cross-section.

    Parameters
    ----------
    log_density : callable
        ``(M, d) -> (M,)``.
    origin, direction : (d,) arrays
        ``direction`` is scaled so that ``t`` is in the units of ``step``.
    curve : callable
        ``g(t (M,)) -> (M, d)``, orthogonal to ``direction``.
    step : float
    """

    def __init__(self, log_density: LogDensity, origin: np.ndarray, direction: np.ndarray,
                 curve: Callable[[np.ndarray], np.ndarray], step: float) -> None:
        self.log_density = log_density
        self.origin = np.asarray(origin, dtype=float)
        self.direction = np.asarray(direction, dtype=float)
        self.unit = self.direction / float(self.direction @ self.direction)
        self.curve = curve
        self.step = float(step)
        self.accepted = 0
        self.proposed = 0

    def __call__(self, x: np.ndarray, lp: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, int]:
        """One move of every chain; returns ``(x, log_density, evaluations)``."""
        t = (x - self.origin) @ self.unit
        tau = self.step * rng.standard_normal(len(x))
        cand = x + tau[:, None] * self.direction + self.curve(t + tau) - self.curve(t)
        lc = self.log_density(cand)
        ok = np.isfinite(lc) & (np.log(rng.random(len(x))) < lc - lp)
        x = np.where(ok[:, None], cand, x)
        lp = np.where(ok, lc, lp)
        self.accepted += int(ok.sum())
        self.proposed += len(x)
        return x, lp, len(x)


#: DE-MC proposals use ``gamma = 1`` (a jump between the population's modes) on this share of the sweeps
DE_UNIT_GAMMA_SHARE = 0.05
#: a differential-evolution move is kept after the burn-in when it accepts at least this share (it is
#: cheap, one evaluation per chain, and its accepted jumps are long)
DE_MIN_ACCEPTANCE = 0.02


class DifferentialEvolutionMove:
    """Ensemble (differential-evolution) Metropolis move over the chains (ter Braak 2006; ter Braak & Vrugt 2008).

    The chains are split at random into two halves.  Each chain ``i`` of the first half
    proposes ``z_i + gamma (z_j - z_k) + e`` with ``j != k`` drawn from the *other* half and
    ``e ~ N(0, diag(jitter^2))`` tiny, and is accepted with probability
    ``min(1, pi(x_i') / pi(x_i))``; then the second half likewise from the updated first.
    ``z = u(x)`` is the state with the curvature of the ridge moves ``straighten`` taken out
    (identity without them): the differences of a population on a curved ridge point off it.

    Why the joint target ``pi(x_1) ... pi(x_C)`` of all chains stays invariant: given the
    other half, the proposal for ``z_i`` is ``z_i`` plus a random vector that does not depend
    on ``x_i`` (a symmetric random-walk proposal), and ``u`` is a bijection with unit
    Jacobian (a composition of shears), so each Metropolis update leaves ``pi(x_i)``
    invariant conditionally on the other half; the chains of one half are updated
    independently given the other, so the product is invariant, and so is the composition
    of the two half-updates (each a conditional update of the joint).  With differences of
    chains of the *same* half, chains would be moved simultaneously from each other's old
    states, and the proposal for ``x_i`` could depend on ``x_i`` itself: neither keeps the target.

    The chains are no longer independent of each other after such a move, while
    :func:`effective_sample_size` treats them as independent; at the ``gamma`` used by the
    slice posterior (0.25) the reported ESS was not optimistic where checked (see
    :func:`~.posterior.ensemble_moves`).

    The population's differences carry the target's shape (a thin ridge's direction, the
    width of a direction the slice reference is too narrow in), so the move mixes along
    directions that a poor fixed reference's ellipses explore only by a slow random walk.

    Parameters
    ----------
    log_density : callable
        ``(M, d) -> (M,)``.
    jitter : (d,) array
        Std of the jitter ``e`` per coordinate (the slice posterior: 1e-6 of the reference std).
    gamma : float, optional
        Scale of the differences; default ``2.38 / sqrt(2 d)`` (ter Braak's optimum for Gaussians).
    straighten : sequence of ShearMove, optional
        Ridge moves with *quadratic* curves (as :func:`~.posterior.ridge_moves` fits) whose
        values are orthogonal to every one of their directions (so the shears commute and
        keep each other's ``t``); their curvature is taken out.  The orthogonality is checked
        at ``t`` = -1, 0, 1, which is complete for quadratics only.

    Attributes
    ----------
    accepted, proposed : int
        Counts over all sweeps so far (both halves).
    min_acceptance : float
        ``DE_MIN_ACCEPTANCE``: the burn-in acceptance below which :func:`elliptical_slice` drops the move.
    """

    def __init__(self, log_density: LogDensity, jitter: np.ndarray, gamma: Optional[float] = None,
                 straighten: Sequence[ShearMove] = ()) -> None:
        self.log_density = log_density
        self.jitter = np.asarray(jitter, dtype=float)
        self.gamma = 2.38 / math.sqrt(2.0 * len(self.jitter)) if gamma is None else float(gamma)
        self.straighten = list(straighten)
        self.min_acceptance = DE_MIN_ACCEPTANCE
        one = np.ones(1)
        self._affine = []                  # per curve: g(0) and the slope, (1, d) each, removed with the curvature
        for mv in self.straighten:
            bent = np.concatenate([mv.curve(one), mv.curve(-one), mv.curve(0 * one)])
            if any(np.max(np.abs(bent @ other.direction)) > 1e-12 * max(np.max(np.abs(bent)), 1e-300)
                   for other in self.straighten):
                raise ValueError("DifferentialEvolutionMove: a curve is not orthogonal to the ridge directions")
            self._affine.append((bent[2:3], 0.5 * (bent[0:1] - bent[1:2])))
        self.accepted = 0
        self.proposed = 0

    def _bend(self, z: np.ndarray, sign: float) -> np.ndarray:
        """``u(x)`` (sign -1) or its inverse ``u^-1(z)`` (sign +1): add or remove each ridge's curvature."""
        for mv, (g0, slope) in zip(self.straighten, self._affine):
            t = (z - mv.origin) @ mv.unit                   # unchanged by every shear (orthogonality)
            z = z + sign * (mv.curve(t) - g0 - t[:, None] * slope)
        return z

    def __call__(self, x: np.ndarray, lp: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, int]:
        """One sweep over both halves of the chains; returns ``(x, log_density, evaluations)``."""
        C = len(x)
        if C < 6:                       # each half needs two other chains at least
            return x, lp, 0
        x, lp = x.copy(), lp.copy()
        gamma = 1.0 if rng.random() < DE_UNIT_GAMMA_SHARE else self.gamma
        perm = rng.permutation(C)
        halves = (perm[:C // 2], perm[C // 2:])
        for mine, other in (halves, halves[::-1]):
            z = self._bend(x, -1.0)
            j = rng.integers(0, len(other), len(mine))
            k = rng.integers(0, len(other) - 1, len(mine))
            k = k + (k >= j)                                        # j != k
            step = gamma * (z[other[j]] - z[other[k]]) + rng.standard_normal((len(mine), x.shape[1])) * self.jitter
            cand = self._bend(z[mine] + step, 1.0)
            lc = self.log_density(cand)
            ok = np.isfinite(lc) & (np.log(rng.random(len(mine))) < lc - lp[mine])
            x[mine[ok]], lp[mine[ok]] = cand[ok], lc[ok]
            self.accepted += int(ok.sum())
            self.proposed += len(mine)
        return x, lp, C
