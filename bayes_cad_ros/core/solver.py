"""The whole solve: GA (paper 4.2), local refinement, posterior sampling, result.

:class:`Solver` is a stepper: each ``step()`` runs one GA step, or the refinement, or the
posterior sampling, and returns a progress record, so a ROS node can publish progress
and stay responsive.  :func:`solve` runs it to the end.  Everything random comes from
one ``numpy.random.Generator`` seeded by ``options.seed``.
"""

import contextlib
import time
from dataclasses import dataclass, field, fields

import numpy as np

from .genetic import GAOptions, GeneticAlgorithm, Progress, SearchSpace
from .model import Model
from .objective import Objective
from .posterior import PosteriorSample, laplace_cov_on_task, positive_definite, sample_posterior
from .refine import quadratic_mode, refine
from .repair import NominalRepair
from .result import SolveResult


@dataclass
class SolverOptions:
    """Options of one solve (GA options nested under ``ga``)."""

    seed: int = 0
    ga: GAOptions = field(default_factory=GAOptions)
    sampler: str = "auto"            # 'auto' | 'prior' | 'laplace'
    n_refine: int = 128              # samples per individual during refinement
    refine_iterations: int = 10
    refine_points: int = 0           # design points per refinement iteration (0: 3 x quadratic terms)
    refine_starts: int = 2           # refine from the best individuals of up to this many basins
    n_posterior: int = 64            # samples per individual for posterior draws
    posterior_draws: int = 300       # X draws per importance round
    posterior_rounds: int = 2
    n_final: int = 1024              # fresh samples for the MAP's log posterior
    keep_samples: int = 200          # equally weighted posterior draws kept in the result
    min_posterior_ess: int = 30      # below this, intervals come from the curvature and a warning
    repair: str = "auto"             # nominal-task repair of GA individuals: auto | on | off
    posterior: str = "auto"          # sample the posterior of X: auto | on | off (off: curvature intervals)
    time_budget: float = 0.0         # seconds; 0 = no limit (the GA stops early when exceeded)
    blas_threads: int = 1            # BLAS threads during the solve (0: leave the library's setting)

    @classmethod
    def from_dict(cls, d, where="solver"):
        """Build from a plain dict; unknown keys are errors naming ``where``."""
        d = dict(d or {})
        ga = d.pop("ga", {}) or {}
        known = {f.name for f in fields(cls)} - {"ga"}
        bad = set(d) - known
        if bad:
            raise ValueError(f"{where}: unknown option(s) {sorted(bad)}; expected {sorted(known | {'ga'})}")
        ga_known = {f.name for f in fields(GAOptions)}
        bad = set(ga) - ga_known
        if bad:
            raise ValueError(f"{where}.ga: unknown option(s) {sorted(bad)}; expected {sorted(ga_known)}")
        opts = cls(**d, ga=GAOptions(**ga))
        return opts.validate(where)

    def validate(self, where="solver"):
        """Raise ValueError naming the first bad option."""
        try:
            self.ga.validate()
        except ValueError as exc:
            raise ValueError(f"{where}.ga: {exc}") from None
        if self.posterior not in ("auto", "on", "off"):
            raise ValueError(f"{where}.posterior: expected 'auto', 'on' or 'off', got {self.posterior!r}")
        if self.repair not in ("auto", "on", "off"):
            raise ValueError(f"{where}.repair: expected 'auto', 'on' or 'off', got {self.repair!r}")
        if self.sampler not in ("auto", "prior", "laplace"):
            raise ValueError(f"{where}.sampler: expected 'auto', 'prior' or 'laplace', got {self.sampler!r}")
        if not isinstance(self.refine_points, int) or self.refine_points < 0:
            raise ValueError(f"{where}.refine_points: expected an integer >= 0, got {self.refine_points!r}")
        for name in ("refine_starts", "n_refine", "n_posterior", "posterior_draws", "posterior_rounds", "n_final",
                     "keep_samples", "min_posterior_ess"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"{where}.{name}: expected a positive integer, got {v!r}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"{where}.seed: expected a non-negative integer, got {self.seed!r}")
        if not isinstance(self.blas_threads, int) or self.blas_threads < 0:
            raise ValueError(f"{where}.blas_threads: expected an integer >= 0, got {self.blas_threads!r}")
        if self.time_budget < 0:
            raise ValueError(f"{where}.time_budget: expected >= 0 seconds, got {self.time_budget!r}")
        return self


_THREADPOOLS = []


@contextlib.contextmanager
def blas_threads(n):
    """Limit the BLAS thread pool to ``n`` threads inside the block (``n = 0``: unchanged).

    The solve's matrix products are small (a population x samples x 84 monomials at most):
    on this project's 2-core VM, shared with other jobs, OpenBLAS's second thread costs more
    in synchronisation than it gains (measured: paper calibration median 0.93-1.16 s with one
    thread, 2.0-3.9 s with two, interleaved runs of the same commit).
    """
    if n <= 0:
        yield
        return
    if not _THREADPOOLS:
        try:
            from threadpoolctl import ThreadpoolController
            _THREADPOOLS.append(ThreadpoolController())
        except ImportError:          # optional: without it the library's default is kept
            _THREADPOOLS.append(None)
    if _THREADPOOLS[0] is None:
        yield
        return
    with _THREADPOOLS[0].limit(limits=n, user_api="blas"):
        yield


class Solver:
    """Stepper over GA generations, refinement and posterior sampling."""

    def __init__(self, model, options=None, problem=""):
        self.model = model if isinstance(model, Model) else Model(model)
        self.opt = (options or SolverOptions()).validate()
        self.problem = problem
        self.rng = np.random.default_rng(self.opt.seed)
        self.objective = Objective(self.model, self.rng, n_samples=self.opt.ga.n0, sampler=self.opt.sampler)
        self.space = SearchSpace.from_model(self.model)
        # a redundant or exactly determined task (no more constrained quantities than
        # unknowns: IK) gets the
        # nominal repair; an over-determined one (calibration) must not: repairing would
        # collapse every individual onto the nominal least-squares fit
        use = self.opt.repair == "on" or (self.opt.repair == "auto" and 0 < self.model.n_repair_features() <= self.model.dx)
        self.repair = NominalRepair(self.model) if use else None
        self.ga = GeneticAlgorithm(self.objective, self.space, self.opt.ga, self.rng, repair=self.repair)
        self.stage = "ga"
        self.result = None
        self._t0 = None
        self._elapsed = 0.0
        self._refined = None
        self._posterior = None

    @property
    def done(self):
        """True when the result is ready."""
        return self.stage == "done"

    def step(self):
        """Advance one step; returns a :class:`Progress`."""
        with blas_threads(self.opt.blas_threads):
            return self._step()

    def _step(self):
        t = time.perf_counter()
        try:
            if self.stage == "ga":
                p = self.ga.step()
                over = self.opt.time_budget > 0 and self._elapsed + time.perf_counter() - t > self.opt.time_budget
                if self.ga.done or over:
                    self.stage = "refine"
                return p
            if self.stage == "refine":
                self._refine()
                self.stage = "posterior"
                return self._progress("refine", self._refined.log_value, self._refined.log_se)
            if self.stage == "posterior":
                self._sample_posterior()
                self.stage = "done"
                return self._progress("done", self.result.log_posterior, self.result.log_posterior_se)
            raise RuntimeError("the solve is done")
        finally:
            self._elapsed += time.perf_counter() - t

    def _progress(self, phase, best, se):
        return Progress(phase, self.ga.generation, 0.0, int(self.objective.n), float(best), float(se),
                        int(self.objective.evaluations), self.objective.mode)

    def _starts(self):
        """Return the GA's best individual and the best ones of other basins (up to refine_starts).

        Another basin: more than a quarter of the search box away (max over unknowns)
        from every start already chosen.  The final population of a multimodal problem
        (the two arms can meet near either base) often holds several.
        """
        ga = self.ga
        order = np.argsort(-np.where(np.isfinite(ga.val), ga.val, -np.inf))
        span = self.space.hi - self.space.lo
        starts = [order[0]]
        for i in order[1:]:
            if len(starts) >= self.opt.refine_starts or not np.isfinite(ga.val[i]):
                break
            if all(np.max(np.abs(ga.X[i] - ga.X[j]) / span) > 0.25 for j in starts):
                starts.append(i)
        return starts, order

    def _refine(self):
        ga = self.ga
        ga.best()
        starts, order = self._starts()
        top = ga.X[order[:max(5, len(order) // 5)]]
        # design scale: the GA population's spread, floored at 1 mm / 1 mrad
        scale = np.maximum(top.std(axis=0), np.maximum(1e-3, 10 * self.space.resolution))
        self.objective.resample(self.opt.n_refine)
        results = [refine(self.objective, ga.X[i], scale, self.space.lo, self.space.hi, self.rng,
                          iterations=self.opt.refine_iterations, n_points=self.opt.refine_points or None,
                          repair=self.repair) for i in starts]
        if len(results) > 1:
            # compare the refined points on one fresh sample set
            self.objective.resample(self.opt.n_final)
            v = self.objective(np.stack([r.x for r in results]), 0.0).log_value
            results = [results[int(np.argmax(v))]] + [r for k, r in enumerate(results) if k != int(np.argmax(v))]
        self._refined = results[0]
        self._refine_starts = len(results)

    def _sample_posterior(self):
        r = self._refined
        obj = self.objective
        obj.resample(self.opt.n_posterior)
        # for a redundant task (IK) the refinement searched along the task manifold only:
        # complete its curvature with the across-manifold term of a Laplace approximation
        redundancy = 0
        if self.repair is not None:
            basis = self.repair.tangent(r.x)
            redundancy = basis.shape[1]
            lc = laplace_cov_on_task(self.model, r.x, r.cov, basis)
            if lc is not None:
                r.cov = lc
        # a strongly redundant task (two arms: 7 free directions) has a broad, flat
        # posterior along its solutions that importance sampling cannot cover with a few
        # hundred draws: curvature intervals (bounded by the joint limits) instead
        sample = self.opt.posterior == "on" or (self.opt.posterior == "auto" and redundancy <= 3)
        try:
            if not sample:
                raise RuntimeError("not sampled")
            ps = sample_posterior(obj, r.x, r.cov, self.space.lo, self.space.hi, self.rng,
                                  n=self.opt.posterior_draws, rounds=self.opt.posterior_rounds)
        except RuntimeError:
            ps = PosteriorSample(r.x[None], np.zeros(1), 0)       # degenerate: curvature fallback below
            ps.history, ps.all_X, ps.all_logG = [0.0], r.x[None], np.array([r.log_value])
            ps.ess = 0.0
        # final MAP: the refined point, the mode of a quadratic fitted to all posterior
        # draws and the posterior mean compete on one fresh sample set (common random
        # numbers make their comparison much sharper than each value's own s.e.)
        mode = quadratic_mode(ps.all_X, ps.all_logG, ps.mean, ps.cov, self.space.lo, self.space.hi)
        names = ["refinement", "quadratic fit to the posterior draws", "posterior mean"]
        cands = [r.x, mode, ps.mean if np.all((ps.mean >= self.space.lo) & (ps.mean <= self.space.hi)) else None]
        if self.repair is not None:
            # redundant task: the MAP lies within the estimator's noise of the nominal task
            # manifold (the task residual costs r^2/S while the precision term changes
            # slowly along it), so report the best candidate projected onto it
            names = [n + " (on the task manifold)" for n in names]
            cands = [self.repair(np.clip(c, self.space.lo, self.space.hi)[None])[0] if c is not None else None
                     for c in cands]
        keep = [i for i, c in enumerate(cands) if c is not None]
        obj.resample(self.opt.n_final)
        est = obj(np.stack([cands[i] for i in keep]), 0.0)
        k = int(np.argmax(est.log_value))
        pick = keep[k]
        x_map = cands[pick]
        final = type(est)(est.log_value[k:k + 1], est.log_se[k:k + 1], est.ess[k:k + 1], est.n, est.mode)
        prior_ess = obj.prior_ess(x_map, 0.0) if self.model.dl else float(obj.n)
        warnings, notes = [], []
        std, ci95, corr, cov = ps.std, ps.ci95, ps.corr, ps.cov
        if ps.ess < self.opt.min_posterior_ess:
            # too few effective draws for sample quantiles: report the curvature (Laplace)
            # intervals instead, and say so
            if sample:
                warnings.append(f"posterior importance sampling degenerate (ESS {ps.ess:.1f} < "
                                f"{self.opt.min_posterior_ess}); intervals from the local curvature")
            else:
                notes.append(f"the task leaves {redundancy} directions of the unknowns free: the posterior is "
                             "broad along its solutions; intervals from the local curvature, bounded by the limits")
            cov = positive_definite(r.cov)
            std = np.sqrt(np.maximum(np.diag(cov), 0.0))
            ci95 = np.clip(np.stack([x_map - 1.96 * std, x_map + 1.96 * std], axis=1),
                           self.space.lo[:, None], self.space.hi[:, None])
            std = np.minimum(std, (self.space.hi - self.space.lo) / np.sqrt(12.0))
            s = np.where(std > 0, std, 1.0)
            corr = cov / np.outer(s, s)
        if final.ess[0] < 10:
            warnings.append(f"Monte Carlo ESS at the MAP is {final.ess[0]:.1f}: its log posterior is unreliable")
        m = self.model
        self.result = SolveResult(
            problem=self.problem, seed=self.opt.seed, success=bool(np.isfinite(final.log_value[0])),
            message="ok" if np.isfinite(final.log_value[0]) else "the MAP has zero estimated probability",
            x=x_map, names=list(m.x_names), units=[v.unit for v in m.x_vars],
            log_posterior=float(final.log_value[0]), log_posterior_se=float(final.log_se[0]),
            mean=ps.mean, std=std, ci95=ci95, corr=corr, cov=cov,
            samples=ps.resample(self.rng, self.opt.keep_samples),
            nfev=int(obj.evaluations), draws=int(obj.draws),
            history=[h.as_dict() for h in self.ga.history],
            complexity=m.graph.complexity(),
            solve_seconds=0.0,
            diagnostics={
                "warnings": warnings,
                "notes": notes,
                "sampler": obj.mode, "ess_at_map": float(final.ess[0]), "n_final": int(final.n),
                "prior_ess_at_map": float(prior_ess), "posterior_ess": ps.ess, "posterior_ess_rounds": ps.history,
                "ga_generations": int(self.ga.generation), "initial_temperature": self.ga.T0,
                "repair": self.repair is not None,
                "intervals_from": "posterior samples" if ps.ess >= self.opt.min_posterior_ess else "local curvature",
                "ga_best_log": float(self.ga.best()[1]) if self.ga.val is not None else None,
                "refine_iterations": int(r.iterations), "refine_history": [float(v) for v in r.history],
                "refine_starts": int(self._refine_starts),
                "map_from": names[pick],
                "map_candidates": {names[i]: float(v) for i, v in zip(keep, est.log_value)},
                **{k: v for k, v in obj.diagnostics().items() if k == "arc_model"},
            },
        )

    def run(self, callback=None, should_stop=None):
        """Step to the end; ``callback(progress)`` after each step; ``should_stop()`` cancels."""
        while not self.done:
            p = self.step()
            if callback is not None:
                callback(p)
            if should_stop is not None and should_stop():
                raise Cancelled("solve cancelled")
        self.result.solve_seconds = self._elapsed
        return self.result


class Cancelled(RuntimeError):
    """Raised by :meth:`Solver.run` when ``should_stop()`` returns True."""


def solve(graph, options=None, callback=None, should_stop=None, problem=""):
    """Solve the problem of a :class:`~.graph.KinematicGraph`; returns a SolveResult."""
    t = time.perf_counter()
    solver = Solver(graph, options, problem=problem)
    res = solver.run(callback, should_stop)
    res.solve_seconds = time.perf_counter() - t
    return res
