"""The annealed, multiprecision genetic algorithm of paper 4.2, as a stepper.

Three phases (4.2.4):

1. ``init``: random population; every individual whose value is 0.0 in double precision
   (log below :data:`LOG_ZERO`) is redrawn and the temperature raised by
   ``dT`` until the whole population is non-null: the initial temperature adapts to the
   problem.  One redraw round per step.  Non-null still allows values that differ by
   factors up to e^745, a landscape too steep for selection to follow from random
   individuals (measured on the calibration: the GA then misses the basin in about one
   session of ten).  So T is then raised further (x1.25 per round) until the population's
   best and median log values differ by at most ``init_spread``.
2. ``anneal``: ``nc1`` generations per temperature, then ``T *= alpha`` until
   ``T < t_eps``; then ``T = 0``.
3. ``augment``: ``nc2`` generations per sample count, then ``N *= beta`` until ``N_max``.

Coding: each unknown on a bit string over its search interval at the paper's resolution
(1e-4 rad, 1e-6 m).  We use the reflected Gray code rather than the paper's plain binary:
neighbouring values then differ by one bit, so mutation can make small moves (plain
binary has "Hamming cliffs", e.g. 0111 -> 1000).  A generation is tournament selection, one-point crossover of pairs,
then mutation of a child with probability 0.2 (bit flips), and elitist replacement (the
best distinct individuals of parents and children).  Values are compared only within one
*stage* (T, N, sampler and sample set); when the stage changes the population is
re-evaluated before the next selection.

``step()`` does one round or one generation and returns a :class:`Progress`; ``done``
tells when the schedule is over.  All randomness comes from ``rng``.
"""

from __future__ import annotations      # the rng: np.random.Generator hints: `bayes-cad check` needs no numpy.random

import math
import sys
from dataclasses import asdict, dataclass
from typing import Any, Callable, Optional, Sequence

import numpy as np

LOG_ZERO = math.log(sys.float_info.min)   # below this the value is 0.0 in double


def _row_keys(bits: np.ndarray) -> list[bytes]:
    """Hashable keys of the rows of a (P, n_bits) uint8 code array."""
    return [r.tobytes() for r in np.packbits(bits, axis=1)]


class ZeroProbability(RuntimeError):
    """Individuals keep zero probability with the laws relaxed to the largest temperature (an infeasible problem)."""


@dataclass
class GAOptions:
    """Options of the GA (paper values where the paper gives them)."""

    population: int = 100
    n0: int = 16                 # samples per individual in phases 1-2
    n_max: int = 64              # samples per individual at the end of phase 3
    alpha: float = 0.8           # temperature reduction factor
    beta: float = 2.0            # sample count growth factor
    nc1: int = 1                 # generations per temperature
    nc2: int = 1                 # generations per sample count
    t_eps: float = 0.1           # below this, T is set to 0
    t_start: float = 0.0         # first temperature tried by the initialisation
    dT: float = 0.5              # initialisation temperature increment
    t_max: float = 1e6           # give up the initialisation beyond this temperature
    init_spread: float = 50.0    # then raise T until max - median log value <= this (0: paper's rule only)
    mutation: float = 0.2        # probability of mutating a child
    tournament: int = 2
    init_factor: int = 1         # draw init_factor x population random individuals, keep the best
    augment_population: int = 50  # phase 3 keeps the best this many (0: all)
    shrink_below: float = 0.6    # no repair: annealing keeps the best augment_population once T < this x T0 (0: off)

    def validate(self) -> "GAOptions":
        """Raise ValueError naming the first bad option."""
        checks = [("population", self.population >= 4), ("n0", self.n0 >= 1), ("n_max", self.n_max >= self.n0),
                  ("alpha", 0 < self.alpha < 1), ("beta", self.beta > 1), ("nc1", self.nc1 >= 1),
                  ("nc2", self.nc2 >= 1), ("t_eps", self.t_eps > 0), ("dT", self.dT > 0),
                  ("mutation", 0 <= self.mutation <= 1), ("tournament", self.tournament >= 1),
                  ("t_start", self.t_start >= 0), ("init_spread", self.init_spread >= 0),
                  ("init_factor", self.init_factor >= 1),
                  ("augment_population", self.augment_population == 0 or self.augment_population >= 4),
                  ("shrink_below", 0 <= self.shrink_below < 1)]
        for name, ok in checks:
            if not ok:
                raise ValueError(f"GA option {name}={getattr(self, name)!r} is out of range")
        return self


@dataclass
class Progress:
    """What one step did."""

    phase: str
    generation: int
    temperature: float
    n_samples: int
    best_log: float
    best_se: float
    evaluations: int
    sampler: str

    def as_dict(self) -> dict:
        """Plain dict (JSON)."""
        return asdict(self)


class SearchSpace:
    """Bit-string coding of the unknowns over their search boxes."""

    def __init__(self, names: Sequence[str], lows: Sequence[float], highs: Sequence[float],
                 resolutions: Sequence[float]) -> None:
        self.names = list(names)
        self.lo = np.asarray(lows, dtype=float)
        self.hi = np.asarray(highs, dtype=float)
        res = np.asarray(resolutions, dtype=float)
        self.bits = np.maximum(1, np.ceil(np.log2((self.hi - self.lo) / res + 1.0))).astype(int)
        if np.any(self.bits > 52):
            raise ValueError("search interval too wide for its resolution (more than 52 bits)")
        self.n_bits = int(self.bits.sum())
        self.offsets = np.concatenate([[0], np.cumsum(self.bits)])
        self.levels = 2.0 ** self.bits - 1.0
        self.resolution = (self.hi - self.lo) / self.levels

    @classmethod
    def from_model(cls, model: Any) -> "SearchSpace":
        """Space of a compiled model's unknowns."""
        v = model.x_vars
        return cls([x.name for x in v], [x.bounds[0] for x in v], [x.bounds[1] for x in v],
                   [x.resolution for x in v])

    def decode(self, bits: np.ndarray) -> np.ndarray:
        """Decode bit strings to values (reflected Gray code per parameter).

        Parameters
        ----------
        bits : (P, n_bits) uint8 array

        Returns
        -------
        (P, dx) array
            Values on each parameter's grid ``lo + k * resolution``.
        """
        out = np.empty((bits.shape[0], len(self.names)))
        for j in range(len(self.names)):
            g = bits[:, self.offsets[j]:self.offsets[j + 1]]
            b = np.bitwise_xor.accumulate(g, axis=1).astype(np.int64)     # Gray -> binary
            k = b @ (1 << np.arange(self.bits[j] - 1, -1, -1, dtype=np.int64))
            out[:, j] = self.lo[j] + k * self.resolution[j]
        return out

    def encode(self, X: np.ndarray) -> np.ndarray:
        """Encode values as the codes of their nearest grid points.

        Parameters
        ----------
        X : (P, dx) or (dx,) array
            Clipped to the search box.

        Returns
        -------
        (P, n_bits) uint8 array
        """
        X = np.atleast_2d(X)
        out = np.zeros((X.shape[0], self.n_bits), dtype=np.uint8)
        for j in range(len(self.names)):
            k = np.clip(np.round((X[:, j] - self.lo[j]) / self.resolution[j]), 0, self.levels[j]).astype(np.int64)
            k = k ^ (k >> 1)                                                  # binary -> Gray
            shifts = np.arange(self.bits[j] - 1, -1, -1, dtype=np.int64)
            out[:, self.offsets[j]:self.offsets[j + 1]] = (k[:, None] >> shifts) & 1
        return out

    def random(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """Return n random codes.

        Parameters
        ----------
        rng : numpy.random.Generator
        n : int

        Returns
        -------
        (n, n_bits) uint8 array
        """
        return rng.integers(0, 2, size=(n, self.n_bits), dtype=np.uint8)


class GeneticAlgorithm:
    """Stepper over the three phases; see the module docstring."""

    NULL_ROUNDS = 20
    REDRAW_SHARE = 0.5      # initialisation: redraw null individuals once at most this share is null

    # objective: a core.objective.Objective (Any: that module imports this one)
    def __init__(self, objective: Any, space: SearchSpace, options: GAOptions, rng: np.random.Generator,
                 repair: Optional[Callable[[np.ndarray], np.ndarray]] = None) -> None:
        self.obj = objective
        self.space = space
        self.opt = options.validate()
        self.rng = rng
        self.repair = repair
        self.phase = "init"
        self.generation = 0
        self.T = float(options.t_start)
        self.N = int(options.n0)
        self.obj.resample(self.N)
        self.pop, self.X = self._fix(space.random(rng, options.population * options.init_factor))
        self.val: Optional[np.ndarray] = None
        self.se: Optional[np.ndarray] = None
        self._stale = True
        self._count = 0                 # generations at the current T or N
        self.history: list[Progress] = []
        self.T0: Optional[float] = None
        self._null_rounds = 0
        # re-weight and gallop through null rounds (see _init_round); the solver sets it for
        # many-relation problems, where every redraw is a costly evaluation
        self.gallop_nulls = False

    def _fix(self, bits: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Decode; with a repair operator, repair and write the result back (Lamarckian)."""
        X = self.space.decode(bits)
        if self.repair is None:
            return bits, X
        bits = self.space.encode(self.repair(X))
        return bits, self.space.decode(bits)

    @property
    def done(self) -> bool:
        """True once phase 3 is over."""
        return self.phase == "done"

    # ------------------------------------------------------------------ evaluation
    def _evaluate(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        est = self.obj(X, self.T)
        return est.log_value, est.log_se

    def _refresh(self) -> None:
        if self._stale:
            self.val, self.se = self._evaluate(self.X)
            self._stale = False

    def _new_stage(self, resample: Optional[int] = None) -> None:
        """T, N or the sample set changed: current values become stale.

        They are re-evaluated together with the next generation's children (one
        objective call per generation); selection meanwhile ranks by the stale values,
        which a change of T by 0.8 or of N by 2 barely reorders.
        """
        if resample is not None:
            self.obj.resample(resample)
        assert self.val is not None, "a stage starts after the first evaluation"
        self.obj.adapt(self.X[int(np.argmax(self.val))], self.T)
        self._stale = True

    # ------------------------------------------------------------------ steps
    def step(self) -> Progress:
        """One initialisation round or one generation; returns its Progress."""
        if self.phase == "init":
            self._init_round()
            return self._record(phase="init")
        elif self.phase == "anneal":
            self._generation()
            p = self._record()
            self._count += 1
            if self._count >= self.opt.nc1:
                self._count = 0
                self.T *= self.opt.alpha
                if self.T < self.opt.t_eps:
                    self.T = 0.0
                    self.phase = "augment"
                    self._shrink(self.opt.augment_population)
                elif self._shrink_now():
                    self._shrink(self.opt.augment_population)
                self._new_stage()
            return p
        elif self.phase == "augment":
            self._generation()
            self._count += 1
            if self._count >= self.opt.nc2:
                self._count = 0
                if self.N >= self.opt.n_max:
                    self.phase = "done"
                    return self._record()
                p = self._record()
                self.N = int(min(self.opt.n_max, math.ceil(self.N * self.opt.beta)))
                self._new_stage(resample=self.N)
                return p
        else:
            raise RuntimeError("the GA is done")
        return self._record()

    def _infeasible(self) -> "ZeroProbability":
        return ZeroProbability(f"GA initialisation: individuals still have zero probability with the laws relaxed to "
                               f"T={self.T:g}: the problem is infeasible as posed (or its search box far too wide); "
                               "check its laws, tolerances and search box")

    def _init_round(self) -> None:
        """Paper's INITIALIZATION: raise T (redrawing null individuals) until none is null.

        With ``gallop_nulls`` (many relations), every individual is re-weighted at each
        raised T (the objective keeps the closing
        poses of the prior sample set: only the kernels are recomputed); those still null
        are redrawn only once at most ``REDRAW_SHARE`` of the population is null: while
        most random individuals are null at this T, fresh ones (exchangeable with them)
        would be null too, and each costs a full evaluation (1000 contacts: ~3000
        evaluations, a third of the solve, when every round redrew).  The temperatures
        are the paper's grid (T += dT, x1.25 after NULL_ROUNDS rounds); rounds that would
        only re-weight are searched by :meth:`_gallop` (~2 log2(k) re-weights for k rounds).
        Otherwise the paper's rounds.  The spread rounds below only re-weight: galloped always
        (the same T as round by round).
        """
        if self.val is None:
            self.val, self.se = self._evaluate(self.X)
        null = self.val < LOG_ZERO
        if np.any(null):
            self._null_round(null)
            return
        spread = float(np.max(self.val) - np.median(self.val))
        if self.opt.init_spread > 0 and spread > self.opt.init_spread and self.T < self.opt.t_max:
            # every individual is non-null, but values still differ by e^spread: the relaxed
            # landscape is too steep to guide the search; widen it further (no redraw needed)
            temps = self._grid(lambda T, k: max(T, self.opt.dT) * 1.25, 0)
            k, (self.val, self.se) = self._gallop(
                temps, lambda v: float(np.max(v) - np.median(v)) <= self.opt.init_spread)
            self.T = temps[k]
            return
        if len(self.val) > self.opt.population:
            # oversampled start: keep the best `population` of the init_factor x population draws
            assert self.se is not None, "evaluated with val"
            keep = np.argsort(-self.val, kind="stable")[:self.opt.population]
            self.pop, self.X, self.val, self.se = self.pop[keep], self.X[keep], self.val[keep], self.se[keep]
        # Re-evaluate(population) at T0, then anneal
        self.T0 = self.T
        self.phase = "anneal" if self.T > 0 else "augment"
        self._new_stage()

    def _null_step(self, T: float, rounds: int) -> float:
        """Return the temperature after null round number ``rounds``: the paper's T += dT, then x1.25.

        After NULL_ROUNDS rounds T grows by 25 % per round (1000 contacts needed ~50 rounds
        of 0.5 to reach T ~ 25; the paper's example needs 17-18 and is unchanged).
        """
        return max(T + self.opt.dT, 1.25 * T) if rounds > self.NULL_ROUNDS else T + self.opt.dT

    def _grid(self, step: Callable[[float, int], float], rounds: int) -> list[float]:
        """Temperatures of the next rounds (one past t_max at most) from the current T."""
        temps: list[float] = []
        T = self.T
        while T <= self.opt.t_max and len(temps) < 10_000:
            rounds += 1
            T = step(T, rounds)
            temps.append(T)
        return temps

    def _gallop(self, temps: list[float],
                ok: Callable[[np.ndarray], Any]) -> tuple[int, tuple[np.ndarray, np.ndarray]]:
        """First index k of ``temps`` at whose T ``ok(values)`` holds (or the last one), with (values, se).

        Probes 1, 2, 4, ... rounds ahead, then bisects: the conditions (few null
        individuals, a small spread) only get truer as T rises and the kernels widen.
        """
        got = {}

        def probe(j: int) -> Any:
            got[j] = self._evaluate_at(temps[j])
            return ok(got[j][0])
        lo, hi, j = -1, len(temps) - 1, 0
        while j < len(temps) - 1:
            if probe(j):
                hi = j
                break
            lo, j = j, 2 * j + 1
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if probe(mid):
                hi = mid
            else:
                lo = mid
        if hi not in got:
            probe(hi)
        return hi, got[hi]

    def _evaluate_at(self, T: float) -> tuple[np.ndarray, np.ndarray]:
        est = self.obj(self.X, T)
        return est.log_value, est.log_se

    def _null_round(self, null: np.ndarray) -> None:
        """One or more null rounds: raise T (gallop while most are null), then redraw the null ones.

        Unless ``gallop_nulls`` (set by the solver for many-relation problems), one round
        of the paper's rule: raise T, redraw the null ones.
        """
        P = len(null)
        if not self.gallop_nulls:
            # the paper's rounds as they were (few relations: a redraw is cheap, and the
            # redrawn population is already selected for being non-null at a lower T)
            self._null_rounds += 1
            self.T = self._null_step(self.T, self._null_rounds)
            if self.T > self.opt.t_max:
                raise self._infeasible()
            self._redraw(null)
            return
        if null.sum() > self.REDRAW_SHARE * P:
            temps = self._grid(self._null_step, self._null_rounds)
            k, (val, se) = self._gallop(temps, lambda v: np.sum(v < LOG_ZERO) <= self.REDRAW_SHARE * P)
            self._null_rounds += k + 1
            self.T = temps[k]
        else:
            self._null_rounds += 1
            self.T = self._null_step(self.T, self._null_rounds)
            assert self.val is not None and self.se is not None, "null rounds follow the first evaluation"
            val, se = self._evaluate_at(self.T) if self.T <= self.opt.t_max else (self.val, self.se)
        if self.T > self.opt.t_max:
            raise self._infeasible()
        self.val, self.se = val, se
        null = self.val < LOG_ZERO
        if np.any(null):
            self._redraw(null)

    def _redraw(self, null: np.ndarray) -> None:
        """Redraw the null individuals and evaluate them at the current T."""
        fresh, Xf = self._fix(self.space.random(self.rng, int(null.sum())))
        self.pop[null] = fresh
        self.X[null] = Xf
        assert self.val is not None and self.se is not None, "redraws follow an evaluation"
        self.val[null], self.se[null] = self._evaluate(self.X[null])

    def _shrink_now(self) -> bool:
        """Whether the annealing keeps only its best ``augment_population`` from here (``shrink_below``).

        Once T has fallen below ``shrink_below`` x T0 the population has found its basin;
        the best half then carries the search (as in the sample-growth phase), at half the
        evaluations per generation.  Not with a repair operator (the redundant tasks: their
        basins are far apart and the GA must keep several).  Measured on the paper
        calibration (0.6: from T ~ 10 of T0 ~ 17, the fourth generation): 20 seeds, max
        position error 1.98 vs 1.91 mm, max yaw error 3.51 vs 4.55 mrad, the truth in every
        95 % interval either way, mean log posterior 71.19 vs 71.17; CPU time per solve
        0.87 of the full population's (paired in-process runs, 6 rounds x 5 seeds).
        """
        share = self.opt.shrink_below
        return (self.repair is None and share > 0 and self.T0 is not None and self.T < share * self.T0
                and 0 < self.opt.augment_population < len(self.X))

    def _shrink(self, n: int) -> None:
        """Keep the best ``n`` individuals (0: all): the basin is found when annealing ends.

        The sample-growth phase then only sharpens the ranking inside it, at up to n_max
        samples per individual, the GA's most expensive generations.
        """
        if 0 < n < len(self.X):
            assert self.val is not None and self.se is not None, "the annealing evaluated them"
            keep = np.argsort(-np.where(np.isfinite(self.val), self.val, -np.inf), kind="stable")[:n]
            self.pop, self.X, self.val, self.se = self.pop[keep], self.X[keep], self.val[keep], self.se[keep]

    def _generation(self) -> None:
        P = len(self.X)
        parents = self._select(P)
        kids = self._crossover(self.pop[parents])
        kids, Xk = self._fix(self._mutate(kids))
        vk, sk = self._evaluate_kids(kids, Xk)
        pop = np.concatenate([self.pop, kids])
        X = np.concatenate([self.X, Xk])
        val = np.concatenate([self.val, vk])
        se = np.concatenate([self.se, sk])
        order = np.lexsort((self.rng.random(len(val)), -val))        # best first, random ties
        packed = np.packbits(pop[order], axis=1)
        keys = np.ascontiguousarray(packed).view(np.dtype((np.void, packed.shape[1])))[:, 0]
        _, first = np.unique(keys, return_index=True)
        keep = order[np.sort(first)][:P]
        if len(keep) < P:                                            # too few distinct: refill
            extra = np.setdiff1d(order, keep)[:P - len(keep)]
            keep = np.concatenate([keep, extra])
        self.pop, self.X, self.val, self.se = pop[keep], X[keep], val[keep], se[keep]
        self.generation += 1

    def _evaluate_kids(self, kids: np.ndarray, Xk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Values (and s.e.) of the children; the parents too when the stage changed (one objective call).

        A child equal to a parent or to an earlier child (crossover of equal parents and no
        mutation: 15-25 % of the children once the population has converged, measured on the
        paper calibration) is not evaluated again: on the stage's common sample set the
        estimate is a function of the individual, so it takes the copy's value.
        """
        P = len(self.X)
        where = {k: i for i, k in enumerate(_row_keys(self.pop))}          # parents, then first copies of children
        src = np.empty(len(kids), dtype=np.int64)
        fresh: list[int] = []
        for j, k in enumerate(_row_keys(kids)):
            if k not in where:
                where[k] = P + len(fresh)
                fresh.append(j)
            src[j] = where[k]
        Xe = Xk[fresh]
        if self._stale:
            Xe = np.concatenate([self.X, Xe])
        v, s = self._evaluate(Xe) if len(Xe) else (np.zeros(0), np.zeros(0))
        if self._stale:
            self.val, self.se, v, s = v[:P], s[:P], v[P:], s[P:]
            self._stale = False
        assert self.val is not None and self.se is not None, "the parents were evaluated"
        val, se = np.concatenate([self.val, v]), np.concatenate([self.se, s])
        return val[src], se[src]

    def _select(self, n: int) -> np.ndarray:
        """Tournament selection: indices of n parents."""
        k = self.opt.tournament
        assert self.val is not None, "generations follow the initialisation"
        cand = self.rng.integers(0, len(self.val), size=(n, k))
        v = np.where(np.isnan(self.val), -np.inf, self.val)[cand]
        return cand[np.arange(n), np.argmax(v, axis=1)]

    def _crossover(self, parents: np.ndarray) -> np.ndarray:
        """One-point crossover of consecutive pairs."""
        n, L = parents.shape
        kids = parents.copy()
        cut = self.rng.integers(1, L, size=n // 2)
        mask = np.arange(L)[None, :] >= cut[:, None]
        a, b = parents[0:2 * (n // 2):2], parents[1:2 * (n // 2):2]
        kids[0:2 * (n // 2):2] = np.where(mask, b, a)
        kids[1:2 * (n // 2):2] = np.where(mask, a, b)
        return kids

    def _mutate(self, kids: np.ndarray) -> np.ndarray:
        """With probability ``mutation`` a child has bits flipped (each with p = 2/L, at least one)."""
        n: int
        L: int
        n, L = kids.shape
        hit = self.rng.random(n) < self.opt.mutation
        flips = (self.rng.random((n, L)) < 2.0 / L) & hit[:, None]
        one = self.rng.integers(0, L, size=n)
        flips[np.arange(n), one] |= hit
        return kids ^ flips.astype(np.uint8)

    # ------------------------------------------------------------------ results
    def best(self) -> tuple[np.ndarray, float, float]:
        """Return the best individual of the current stage (its values re-evaluated if stale).

        Returns
        -------
        x : (dx,) array
        log_value, log_se : float
        """
        self._refresh()
        assert self.val is not None and self.se is not None, "_refresh evaluated them"
        i = int(np.argmax(self.val))
        return self.X[i].copy(), float(self.val[i]), float(self.se[i])

    def _record(self, phase: Optional[str] = None) -> Progress:
        if self.val is not None and self.se is not None and not self._stale:
            i = int(np.argmax(self.val))
            best, se = float(self.val[i]), float(self.se[i])
        else:
            best, se = float("nan"), float("nan")
        p = Progress(phase or self.phase, self.generation, float(self.T), int(self.obj.n), best, se,
                     int(self.obj.evaluations), self.obj.mode)
        self.history.append(p)
        return p
