"""Distributions over single parameters, with the temperature-relaxed kernels of paper 4.2.2.

Each distribution offers

* ``sample(rng, size)``: direct sampling where a sampler exists, Metropolis otherwise;
* ``log_pdf(x)``: the normalised log density (used for priors and importance weights);
* ``log_kernel(x, T)``: log of the relaxed kernel ``G^T`` with ``G^T -> G`` as ``T -> 0``;
* ``moments()``: mean and variance, and ``gaussian_approx(T)``: the Gaussian that the
  Laplace importance proposal uses for this law (``None`` for flat laws).

Parameters may be numpy arrays: a stack of laws of one kind is one object whose
parameters have a leading batch axis, broadcast against ``x`` of shape (B, ...).

Relaxation.  Gaussians widen as ``sigma (1 + T)`` as in the paper.  Hard edges (interval
ends, the half-Gaussian's ``t >= 0``, inequality constraints) get Gaussian tails
``exp(-d^2 / (2 (w T)^2))`` of width ``w T``, where ``w`` is the law's own scale (the
interval width, ``sigma``, or a constraint scale).  The paper writes the interval tail as
``exp(-d^2 / (b - a)^T)``, which depends on the length unit (it narrows with ``T`` when
``b - a < 1``); our form is unit-free and still tends to the hard edge as ``T -> 0``.
"""

from __future__ import annotations      # the rng: np.random.Generator hints: `bayes-cad check` needs no numpy.random

import math
from typing import Any, Callable, Iterable, Mapping, Optional, Union, cast

import numpy as np
from numpy.typing import ArrayLike

#: a law's parameter, or a value of x: a float, or an array for a stack of laws (B,) / values (B, ...)
FloatOrArray = Union[float, np.ndarray]
#: ``size`` of ``rng`` draws
Size = Optional[Union[int, tuple[int, ...]]]

_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


def _bc(p: ArrayLike, x: ArrayLike) -> np.ndarray:
    """Reshape a batched parameter (B,) so it broadcasts against x of shape (B, ...)."""
    p = np.asarray(p, dtype=float)
    if p.ndim == 0:
        return p
    return p.reshape(p.shape + (1,) * (np.ndim(x) - p.ndim))


def _edge_tail(d: FloatOrArray, width: FloatOrArray, T: float) -> FloatOrArray:
    """Log of the relaxed tail beyond a hard edge at distance ``d >= 0``."""
    if T <= 0.0:
        return np.where(d > 0.0, -np.inf, 0.0)
    return -0.5 * (d / (width * T)) ** 2


class Distribution:
    """Base class: a law over one real parameter."""

    kind = "distribution"
    fields: tuple = ()

    def __init__(self, **params: Any) -> None:
        for k in self.fields:
            setattr(self, k, np.asarray(params[k], dtype=float) if np.ndim(params[k]) else float(params[k]))

    def params(self) -> dict[str, FloatOrArray]:
        """Return the parameters as a dict of floats or arrays."""
        return {k: getattr(self, k) for k in self.fields}

    def to_spec(self) -> dict[str, Any]:
        """Return a plain dict (JSON/YAML) describing this law."""
        spec: dict[str, Any] = {"type": self.kind}
        for k in self.fields:
            v = getattr(self, k)
            spec[k] = v.tolist() if isinstance(v, np.ndarray) else float(v)
        return spec

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={getattr(self, k)!r}" for k in self.fields)
        return f"{type(self).__name__}({args})"

    def __eq__(self, other: object) -> bool:
        return type(self) is type(other) and all(
            np.array_equal(getattr(self, k), getattr(other, k)) for k in self.fields)

    def __hash__(self) -> int:
        return hash((type(self).__name__,) + tuple(np.asarray(getattr(self, k)).tobytes() for k in self.fields))

    @classmethod
    def stack(cls, laws: Iterable["Distribution"]) -> "Distribution":
        """Stack laws of this class into one batched law.

        Parameters
        ----------
        laws : iterable of B scalar laws of this class

        Returns
        -------
        Distribution
            One law whose parameters are (B,) arrays.
        """
        return cls(**{k: np.array([float(getattr(law, k)) for law in laws]) for k in cls.fields})

    def log_kernel(self, x: FloatOrArray, T: float = 0.0) -> FloatOrArray:
        """Log of the relaxed kernel at temperature T (T=0: the exact law).

        Parameters
        ----------
        x : float or (B, ...) array
            Values; a batched law's (B,) parameters broadcast along the leading axis.
        T : float
            Temperature (>= 0).

        Returns
        -------
        float or (B, ...) array
            ``log G^T(x)`` (``-inf`` outside a hard support at T = 0).
        """
        raise NotImplementedError

    def log_pdf(self, x: FloatOrArray) -> FloatOrArray:
        """Normalised log density (the T = 0 kernel).

        Parameters
        ----------
        x : float or (B, ...) array

        Returns
        -------
        float or (B, ...) array
        """
        return self.log_kernel(x, 0.0)

    def gaussian_approx(self, T: float = 0.0) -> Optional[tuple[FloatOrArray, FloatOrArray]]:
        """Return the Gaussian used by the Laplace proposal, or None if flat.

        Parameters
        ----------
        T : float
            Temperature.

        Returns
        -------
        (mean, std) : floats or (B,) arrays, or None
        """
        mean, var = self.moments(T)
        return mean, np.sqrt(var)

    def moments(self, T: float = 0.0) -> tuple[FloatOrArray, FloatOrArray]:
        """Mean and variance of the (relaxed) law.

        Parameters
        ----------
        T : float
            Temperature.

        Returns
        -------
        (mean, variance) : floats or (B,) arrays
        """
        raise NotImplementedError

    def tilted_moments(self, m: FloatOrArray, v: FloatOrArray, T: float = 0.0) -> tuple[FloatOrArray, FloatOrArray]:
        """Mean and variance of ``N(x; m, v) * kernel(x)`` (for expectation propagation).

        The default treats the kernel as its Gaussian approximation, which is exact for
        Gaussian kernels.

        Parameters
        ----------
        m, v : float or (B, ...) arrays
            Mean and variance of the cavity Gaussian.
        T : float
            Temperature.

        Returns
        -------
        (mean, variance) : floats or (B, ...) arrays
        """
        # laws without a Gaussian factor (None) override this method
        mu, sd = cast(tuple[FloatOrArray, FloatOrArray], self.gaussian_approx(T))
        mu = _bc(mu, m)
        prec = 1.0 / v + 1.0 / _bc(sd, m) ** 2
        return (m / v + mu / _bc(sd, m) ** 2) / prec, 1.0 / prec

    def support(self) -> tuple[float, float]:
        """(low, high) of the support; infinite for unbounded laws."""
        return -np.inf, np.inf

    def search_range(self, k: float = 6.0) -> tuple[float, float]:
        """Return a finite interval holding practically all the mass (for the GA's search box).

        Parameters
        ----------
        k : float
            Half width in standard deviations, clipped to the support.

        Returns
        -------
        (low, high) : floats
        """
        lo, hi = self.support()
        mean, var = self.moments()
        sd = float(np.sqrt(var))
        return (float(max(lo, mean - k * sd)), float(min(hi, mean + k * sd)))


class Gaussian(Distribution):
    """Normal law N(mu, sigma^2); relaxed as N(mu, (sigma (1 + T))^2)."""

    kind = "gaussian"
    fields = ("mu", "sigma")
    mu: FloatOrArray
    sigma: FloatOrArray

    def __init__(self, mu: ArrayLike = 0.0, sigma: ArrayLike = 1.0) -> None:
        super().__init__(mu=mu, sigma=sigma)
        if np.any(np.asarray(self.sigma) <= 0):
            raise ValueError(f"gaussian sigma must be > 0, got {self.sigma}")

    def sample(self, rng: np.random.Generator, size: Size = None) -> FloatOrArray:
        """Draw from the law."""
        return rng.normal(self.mu, self.sigma, size)

    def log_kernel(self, x: FloatOrArray, T: float = 0.0) -> FloatOrArray:
        """Relaxed Gaussian kernel (normalised at every T, as in the paper)."""
        s = _bc(self.sigma, x) * (1.0 + T)
        z = (x - _bc(self.mu, x)) / s
        return -0.5 * z * z - np.log(s) - _LOG_SQRT_2PI

    def moments(self, T: float = 0.0) -> tuple[FloatOrArray, FloatOrArray]:
        """Mean and variance."""
        return self.mu, (self.sigma * (1.0 + T)) ** 2


class Uniform(Distribution):
    """Uniform law on [low, high]; relaxed tails of width (high - low) T."""

    kind = "uniform"
    fields = ("low", "high")
    low: FloatOrArray
    high: FloatOrArray

    def __init__(self, low: ArrayLike = 0.0, high: ArrayLike = 1.0) -> None:
        super().__init__(low=low, high=high)
        if np.any(np.asarray(self.high) <= np.asarray(self.low)):
            raise ValueError(f"uniform needs low < high, got [{self.low}, {self.high}]")

    def sample(self, rng: np.random.Generator, size: Size = None) -> FloatOrArray:
        """Draw from the law."""
        return rng.uniform(self.low, self.high, size)

    def log_kernel(self, x: FloatOrArray, T: float = 0.0) -> FloatOrArray:
        """Flat inside, relaxed Gaussian tails outside."""
        lo, hi = _bc(self.low, x), _bc(self.high, x)
        w = hi - lo
        d = np.maximum(lo - x, 0.0) + np.maximum(x - hi, 0.0)
        return _edge_tail(d, w, T) - np.log(w)

    def moments(self, T: float = 0.0) -> tuple[FloatOrArray, FloatOrArray]:
        """Mean and variance (of the unrelaxed law)."""
        return 0.5 * (self.low + self.high), (self.high - self.low) ** 2 / 12.0

    def gaussian_approx(self, T: float = 0.0) -> Optional[tuple[FloatOrArray, FloatOrArray]]:
        """Return None: a flat law gives no information to a Laplace proposal."""
        return None

    def support(self) -> tuple[float, float]:
        """Return the interval."""
        return float(self.low), float(self.high)


class HalfGaussian(Distribution):
    """One-sided normal: density 2 N(x; lower, sigma^2) for x >= lower, 0 below.

    The contact non-overlap law of paper 7.3 (``tz >= 0``, sigma_c = 0.5 mm).  Relaxed
    with sigma (1 + T) above the edge and a Gaussian tail of width sigma T below it.
    """

    kind = "half_gaussian"
    fields = ("sigma", "lower")
    sigma: FloatOrArray
    lower: FloatOrArray

    def __init__(self, sigma: ArrayLike = 1.0, lower: ArrayLike = 0.0) -> None:
        super().__init__(sigma=sigma, lower=lower)
        if np.any(np.asarray(self.sigma) <= 0):
            raise ValueError(f"half_gaussian sigma must be > 0, got {self.sigma}")

    def sample(self, rng: np.random.Generator, size: Size = None) -> FloatOrArray:
        """Draw from the law."""
        return self.lower + np.abs(rng.normal(0.0, self.sigma, size))

    def log_kernel(self, x: FloatOrArray, T: float = 0.0) -> FloatOrArray:
        """Relaxed one-sided kernel, continuous at the edge."""
        s = _bc(self.sigma, x)
        d = np.subtract(x, _bc(self.lower, x))
        s_pos = s * (1.0 + T)
        norm = math.log(2.0) - np.log(s_pos) - _LOG_SQRT_2PI
        if np.ndim(d) == 0:
            return self._log_kernel_plain(d, s, s_pos, norm, T)
        # in place on the fresh d (~300 calls on 10^5 elements per paper calibration solve);
        # bit for bit the plain formula: above the edge its tail term is -0.0, below it the
        # Gaussian term is, and (-d)^2 = d^2
        if T <= 0.0:
            z = np.divide(d, s_pos)
            u = np.multiply(0.5, z)
            u *= z
            return np.where(d >= 0.0, np.subtract(norm, u, out=u), -np.inf)
        z = np.divide(d, np.where(d >= 0.0, s_pos, s * T))
        z *= z
        z *= -0.5
        z += norm
        return z

    @staticmethod
    def _log_kernel_plain(d: FloatOrArray, s: FloatOrArray, s_pos: FloatOrArray, norm: FloatOrArray,
                          T: float) -> FloatOrArray:
        """:meth:`log_kernel` at ``d = x - lower``, as written (the reference of the in-place version)."""
        if T <= 0.0:
            z = d / s_pos
            return np.where(d >= 0.0, norm - 0.5 * z * z, -np.inf)
        pos = -0.5 * (np.maximum(d, 0.0) / s_pos) ** 2
        return norm + pos + _edge_tail(np.maximum(-d, 0.0), s, T)

    def moments(self, T: float = 0.0) -> tuple[FloatOrArray, FloatOrArray]:
        """Moments of the two-piece normal (sigma T below, sigma (1 + T) above the edge)."""
        s1 = self.sigma * T
        s2 = self.sigma * (1.0 + T)
        c = math.sqrt(2.0 / math.pi)
        # two-piece normal with mode at `lower`, normalised; s1 = 0 gives the half-normal
        mean = self.lower + c * (s2 - s1)
        var = (1.0 - 2.0 / math.pi) * (s2 - s1) ** 2 + s1 * s2
        return mean, var

    def gaussian_approx(self, T: float = 0.0) -> Optional[tuple[FloatOrArray, FloatOrArray]]:
        """Return the law's Gaussian factor ``N(lower, sigma (1 + T))``, which dominates the kernel.

        The half-Gaussian is that Gaussian times the indicator of ``x >= lower`` (at T = 0;
        below the edge the relaxed tail is narrower still).  A proposal built from it
        gives importance weights that are flat inside the feasible region and zero
        outside, instead of the heavy-tailed weights of a moment-matched Gaussian.
        """
        return self.lower, self.sigma * (1.0 + T)

    def tilted_moments(self, m: FloatOrArray, v: FloatOrArray, T: float = 0.0) -> tuple[FloatOrArray, FloatOrArray]:
        """Moments of ``N(x; m, v)`` times the (two-piece) relaxed kernel, in closed form."""
        from scipy.special import erfcx, log_ndtr      # lazy: scipy.special costs ~0.15 s to import
        lower = _bc(self.lower, m)
        s = _bc(self.sigma, m)
        z = m - lower
        pieces = [(s * (1.0 + T), +1.0)]
        if T > 0.0:
            pieces.append((s * T, -1.0))
        logZ, E, V = [], [], []
        for width, side in pieces:
            vp = 1.0 / (1.0 / v + 1.0 / width ** 2)
            mp = vp * z / v
            sp = np.sqrt(vp)
            logC = 0.5 * np.log(vp / v) + 0.5 * (mp * mp / vp - z * z / v)
            beta = side * mp / sp                      # mass of the half-line is Phi(beta)
            logPhi = log_ndtr(beta)
            lam = math.sqrt(2.0 / math.pi) / erfcx(-beta / math.sqrt(2.0))   # phi(beta) / Phi(beta), stable
            E.append(mp + side * sp * lam)
            # 1 - beta lam - lam^2 cancels badly deep in the tail (beta << 0), where it
            # tends to 1 / beta^2; keep it positive and of that order there
            vf = 1.0 - beta * lam - lam * lam
            vf = np.where(beta < -4.0, np.maximum(vf, 0.5 / np.maximum(beta * beta, 16.0)), vf)
            V.append(vp * np.maximum(vf, 1e-12))
            logZ.append(logC + logPhi)
        if len(pieces) == 1:
            return lower + E[0], V[0]
        top = np.maximum(logZ[0], logZ[1])
        w0, w1 = np.exp(logZ[0] - top), np.exp(logZ[1] - top)
        mean = (w0 * E[0] + w1 * E[1]) / (w0 + w1)
        m2 = (w0 * (V[0] + E[0] ** 2) + w1 * (V[1] + E[1] ** 2)) / (w0 + w1)
        return lower + mean, np.maximum(m2 - mean * mean, 1e-300)

    def support(self) -> tuple[float, float]:
        """[lower, inf)."""
        return float(self.lower), np.inf


class Fixed(Distribution):
    """Dirac at ``value`` (an equality); relaxed as a Gaussian of width ``scale T``."""

    kind = "fixed"
    fields = ("value", "scale")
    value: FloatOrArray
    scale: FloatOrArray

    def __init__(self, value: ArrayLike = 0.0, scale: ArrayLike = 1e-3) -> None:
        super().__init__(value=value, scale=scale)

    def sample(self, rng: np.random.Generator, size: Size = None) -> FloatOrArray:
        """Return the value, repeated."""
        return np.full(size if size is not None else (), self.value, dtype=float)

    def log_kernel(self, x: FloatOrArray, T: float = 0.0) -> FloatOrArray:
        """0 at the value, relaxed Gaussian elsewhere."""
        return _edge_tail(np.abs(x - _bc(self.value, x)), _bc(self.scale, x), T)

    def moments(self, T: float = 0.0) -> tuple[FloatOrArray, FloatOrArray]:
        """Mean and variance of the relaxed kernel (0 variance at T = 0)."""
        return self.value, (self.scale * T) ** 2

    def gaussian_approx(self, T: float = 0.0) -> Optional[tuple[FloatOrArray, FloatOrArray]]:
        """Return the relaxed equality as a Gaussian (None at T = 0: it informs the proposal only once relaxed)."""
        return (self.value, self.scale * T) if T > 0 else None

    def support(self) -> tuple[float, float]:
        """Return the point."""
        return float(self.value), float(self.value)


class Inequality(Distribution):
    """Kernel of the constraint ``c <= 0``: 1 when it holds, relaxed tail of width ``scale T``."""

    kind = "inequality"
    fields = ("scale",)
    scale: FloatOrArray

    def __init__(self, scale: ArrayLike = 1.0) -> None:
        super().__init__(scale=scale)

    def log_kernel(self, x: FloatOrArray, T: float = 0.0) -> FloatOrArray:
        """0 where c <= 0, relaxed tail beyond."""
        return _edge_tail(np.maximum(x, 0.0), _bc(self.scale, x), T)

    def gaussian_approx(self, T: float = 0.0) -> Optional[tuple[FloatOrArray, FloatOrArray]]:
        """Inequalities are handled by the importance weights, not by the proposal."""
        return None

    def moments(self, T: float = 0.0) -> tuple[FloatOrArray, FloatOrArray]:
        """Not a proper law."""
        raise TypeError("an inequality constraint has no moments")


class Custom(Distribution):
    """A law given only by a log density; sampled by Metropolis (paper 4.1.2).

    ``log_density`` must accept arrays.  Relaxation tempers the density,
    ``G^T = G^(1 / (1 + T))``, which widens it and tends to ``G`` as ``T -> 0``.
    """

    kind = "custom"
    fields = ()

    def __init__(self, log_density: Callable[[FloatOrArray], ArrayLike], x0: float = 0.0, step: float = 1.0,
                 mean: Optional[float] = None, std: Optional[float] = None, burn: int = 200) -> None:
        self.log_density = log_density
        self.x0 = float(x0)
        self.step = float(step)
        self.burn = int(burn)
        self._mean = mean
        self._std = std

    def __repr__(self) -> str:
        return f"Custom(x0={self.x0}, step={self.step})"

    def __eq__(self, other: object) -> bool:
        return self is other

    __hash__ = object.__hash__

    def to_spec(self) -> dict[str, Any]:
        """Refuse: custom laws hold code and cannot be written to a file."""
        raise TypeError("a custom law cannot be serialised")

    def sample(self, rng: np.random.Generator, size: Size = None) -> FloatOrArray:
        """Metropolis samples from the density (many short chains in parallel)."""
        n = int(np.prod(size)) if size is not None else 1
        out = metropolis(self.log_density, self.x0, n, rng, step=self.step, burn=self.burn)
        return out.reshape(size) if size is not None else out[0]

    def log_kernel(self, x: FloatOrArray, T: float = 0.0) -> FloatOrArray:
        """Tempered log density."""
        return np.asarray(self.log_density(x), dtype=float) / (1.0 + T)

    def moments(self, T: float = 0.0) -> tuple[FloatOrArray, FloatOrArray]:
        """Mean and variance, as given or estimated once from a chain."""
        if self._mean is None:
            s = np.asarray(self.sample(np.random.default_rng(0), 4000))
            self._mean, self._std = float(s.mean()), float(s.std())
        return self._mean, cast(float, self._std) ** 2 * (1.0 + T)     # both set together


def metropolis(log_density: Callable[[np.ndarray], ArrayLike], x0: float, n: int, rng: np.random.Generator,
               step: float = 1.0, burn: int = 200, chains: int = 64, thin: int = 2) -> np.ndarray:
    """Random-walk Metropolis samples of a 1-D log density, ``chains`` chains in parallel.

    Chains start at ``x0`` plus a small jitter and are burnt in for ``burn`` steps; every
    ``thin``-th state is kept.

    Parameters
    ----------
    log_density : callable
        Vectorised ``log p``: (chains,) array -> (chains,) array.
    x0 : float
        Start (the density must be finite there).
    n : int
        Number of samples.
    rng : numpy.random.Generator
    step : float
        Random-walk standard deviation.
    burn, chains, thin : int

    Returns
    -------
    (n,) array
    """
    chains = int(max(1, min(chains, n)))
    per_chain = -(-n // chains)
    x = np.full(chains, float(x0)) + 1e-3 * step * rng.standard_normal(chains)
    lp = np.asarray(log_density(x), dtype=float)
    if not np.all(np.isfinite(lp)):
        x = np.full(chains, float(x0))
        lp = np.asarray(log_density(x), dtype=float)
        if not np.all(np.isfinite(lp)):
            raise ValueError("metropolis: log density is not finite at x0")
    kept = []
    total = burn + per_chain * thin
    for i in range(total):
        prop = x + step * rng.standard_normal(chains)
        lp_prop = np.asarray(log_density(prop), dtype=float)
        accept = np.log(rng.uniform(size=chains)) < lp_prop - lp
        x = np.where(accept, prop, x)
        lp = np.where(accept, lp_prop, lp)
        if i >= burn and (i - burn) % thin == 0:
            kept.append(x.copy())
    return np.concatenate(kept)[:n]


KINDS = {cls.kind: cls for cls in (Gaussian, Uniform, HalfGaussian, Fixed, Inequality)}


def from_spec(spec: Mapping[str, Any]) -> Distribution:
    """Build a law from a dict such as ``{"type": "gaussian", "mu": 0, "sigma": 0.01}``.

    Parameters
    ----------
    spec : mapping
        ``type`` (a key of :data:`KINDS`) and the law's fields.

    Returns
    -------
    Distribution
    """
    spec = dict(spec)
    kind = spec.pop("type")
    if kind not in KINDS:
        raise ValueError(f"unknown distribution type {kind!r}; expected one of {sorted(KINDS)}")
    return KINDS[kind](**spec)
