"""The whole solve: GA (paper 4.2), local refinement, posterior sampling, result.

:class:`Solver` is a stepper: each ``step()`` runs one GA step, or the refinement, or the
posterior sampling, and returns a progress record, so a ROS node can publish progress
and stay responsive.  :func:`solve` runs it to the end.  Everything random comes from
one ``numpy.random.Generator`` seeded by ``options.seed``.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Any, Callable, Iterator, Optional

import numpy as np

from .genetic import GAOptions, GeneticAlgorithm, Progress, SearchSpace

if TYPE_CHECKING:      # the engine modules are imported when a Solver is built, not by `bayes-cad check`
    from .objective import LogEstimate
    from .posterior import PosteriorSample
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
    posterior_sampler: str = "auto"  # auto | importance | slice (joint elliptical slice over X and L)
    slice_below_ess: float = 0.1     # auto: slice when the objective's ESS at the GA's best < this x N
    slice_chains: int = 48
    slice_iterations: int = 60       # kept iterations per chain
    slice_burn: int = 20
    time_budget: float = 0.0         # seconds; 0 = no limit (the GA stops early when exceeded)
    blas_threads: int = 1            # BLAS threads during the solve (0: leave the library's setting)
    ga_settle: bool = True           # stop annealing once T < 1 and the GA's best settled (Solver._settled)
    jit: str = "auto"                # compiled kernels (numba): auto | on | off (auto: see Solver._use_jit)

    @classmethod
    def from_dict(cls, d: Optional[dict], where: str = "solver") -> "SolverOptions":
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

    def validate(self, where: str = "solver") -> "SolverOptions":
        """Raise ValueError naming the first bad option."""
        try:
            self.ga.validate()
        except ValueError as exc:
            raise ValueError(f"{where}.ga: {exc}") from None
        if self.posterior not in ("auto", "on", "off"):
            raise ValueError(f"{where}.posterior: expected 'auto', 'on' or 'off', got {self.posterior!r}")
        if self.repair not in ("auto", "on", "off"):
            raise ValueError(f"{where}.repair: expected 'auto', 'on' or 'off', got {self.repair!r}")
        if self.posterior_sampler not in ("auto", "importance", "slice"):
            raise ValueError(f"{where}.posterior_sampler: expected 'auto', 'importance' or 'slice', "
                             f"got {self.posterior_sampler!r}")
        if not 0 <= self.slice_below_ess <= 1:
            raise ValueError(f"{where}.slice_below_ess: expected a number in [0, 1], got {self.slice_below_ess!r}")
        if self.sampler not in ("auto", "prior", "laplace"):
            raise ValueError(f"{where}.sampler: expected 'auto', 'prior' or 'laplace', got {self.sampler!r}")
        if not isinstance(self.refine_points, int) or self.refine_points < 0:
            raise ValueError(f"{where}.refine_points: expected an integer >= 0, got {self.refine_points!r}")
        for name in ("refine_starts", "n_refine", "n_posterior", "posterior_draws", "posterior_rounds", "n_final",
                     "keep_samples", "min_posterior_ess", "slice_chains", "slice_iterations", "slice_burn"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"{where}.{name}: expected a positive integer, got {v!r}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"{where}.seed: expected a non-negative integer, got {self.seed!r}")
        if not isinstance(self.ga_settle, bool):
            raise ValueError(f"{where}.ga_settle: expected true or false, got {self.ga_settle!r}")
        if self.jit not in ("auto", "on", "off"):
            raise ValueError(f"{where}.jit: expected 'auto', 'on' or 'off', got {self.jit!r}")
        if not isinstance(self.blas_threads, int) or self.blas_threads < 0:
            raise ValueError(f"{where}.blas_threads: expected an integer >= 0, got {self.blas_threads!r}")
        if self.time_budget < 0:
            raise ValueError(f"{where}.time_budget: expected >= 0 seconds, got {self.time_budget!r}")
        return self


_THREADPOOLS: list = []


@contextlib.contextmanager
def blas_threads(n: int) -> Iterator[None]:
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

    def __init__(self, model: Any, options: Optional[SolverOptions] = None, problem: str = "") -> None:
        from .model import Model
        from .objective import Objective
        from .repair import NominalRepair
        self.model = model if isinstance(model, Model) else Model(model)
        self.opt = (options or SolverOptions()).validate()
        self.problem = problem
        self.rng = np.random.default_rng(self.opt.seed)
        jit = self._use_jit()
        self.model.jit = jit
        self.objective = Objective(self.model, self.rng, n_samples=self.opt.ga.n0, sampler=self.opt.sampler, jit=jit)
        self.space = SearchSpace.from_model(self.model)
        # a redundant or exactly determined task (no more constrained quantities than
        # unknowns: IK) gets the
        # nominal repair; an over-determined one (calibration) must not: repairing would
        # collapse every individual onto the nominal least-squares fit
        use = self.opt.repair == "on" or (self.opt.repair == "auto" and 0 < self.model.n_repair_features() <= self.model.dx)
        self.repair = NominalRepair(self.model) if use else None
        self.ga = GeneticAlgorithm(self.objective, self.space, self.opt.ga, self.rng, repair=self.repair)
        # many relations (1000 contacts): no redraws while most are null (measured: the
        # initialisation 3142 -> ~1800 evaluations, 30 -> 10 s on the loaded host); fewer
        # (the 40-contact self-calibration): the paper's redraws, whose population the
        # GA's basin checks were tuned on
        self.ga.gallop_nulls = self.repair is None and self.model.n_cycles() >= self.GALLOP_MIN_RELATIONS
        self.stage = "ga"
        self.result: Any = None
        self._elapsed = 0.0
        self._refined: Any = None
        self._sampler = "importance"
        self._probe_ess = float("nan")
        self._stage_seconds: dict = {}
        self._ga_stop: Optional[str] = None
        self._best_seen: dict[int, np.ndarray] = {}   # annealing generation -> the GA's best then (the last few)
        self._settle_seen: Optional[np.ndarray] = None

    JIT_MIN_RELATIONS = 10
    GALLOP_MIN_RELATIONS = 200

    def _use_jit(self) -> bool:
        """Whether to use the compiled kernels.

        ``auto``: when the unknowns drive revolute chains (IK: the chain kernel saves
        1-1.5 s of a 3 s two-arm solve, measured) or the problem has at least
        ``JIT_MIN_RELATIONS`` relation links.  With the fused arc-model closing poses
        (:func:`.kernels.poly_closing`) beside the EP kernel, the paper's 10-contact
        calibration takes 0.77 of the numpy path's CPU time per solve (interleaved runs,
        5 seeds, identical answers to round-off).  Loading numba and the cached kernels
        costs ~0.4 s CPU (~1 s wall on the loaded VM) once per process: the node's
        worker loads them when it is ready (:func:`.warmup.warm`); the first solve of any
        other process pays it (a one-shot CLI solve is slower, a session of solves faster).
        The choice depends on the problem only, never on what the process has loaded: the
        compiled and numpy paths agree to round-off, not bit for bit, and the node's worker
        must reproduce the CLI exactly.
        """
        if self.opt.jit == "off":
            return False
        big = self.model.n_cycles() >= self.JIT_MIN_RELATIONS or self.model.x_revolute_frames() >= 6
        if self.opt.jit == "auto" and not big:
            return False
        from . import kernels
        return kernels.available()

    @property
    def done(self) -> bool:
        """True when the result is ready."""
        return self.stage == "done"

    def step(self) -> Progress:
        """Advance one step; returns a :class:`Progress`."""
        with blas_threads(self.opt.blas_threads):
            return self._step()

    def _step(self) -> Progress:
        t = time.perf_counter()
        stage = self.stage
        try:
            if self.stage == "ga":
                phase = self.ga.phase
                p = self.ga.step()
                over = self.opt.time_budget > 0 and self._elapsed + time.perf_counter() - t > self.opt.time_budget
                if self.ga.done or over or (phase == "anneal" and (self._basin_found() or self._settled())):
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
            dt = time.perf_counter() - t
            self._elapsed += dt
            self._stage_seconds[stage] = self._stage_seconds.get(stage, 0.0) + dt

    def _progress(self, phase: str, best: float, se: float) -> Progress:
        return Progress(phase, self.ga.generation, 0.0, int(self.objective.n), float(best), float(se),
                        int(self.objective.evaluations), self.objective.mode)

    def _starts(self) -> tuple[list, np.ndarray]:
        """Return the GA's best individual and the best ones of other basins (up to refine_starts).

        Another basin: more than a quarter of the search box away (max over unknowns)
        from every start already chosen.  The final population of a multimodal problem
        (the two arms can meet near either base) often holds several.
        """
        ga = self.ga
        assert ga.val is not None, "called after ga.best() evaluated the population"
        order = np.argsort(-np.where(np.isfinite(ga.val), ga.val, -np.inf))
        span = self.space.hi - self.space.lo
        starts = [order[0]]
        for i in order[1:]:
            if len(starts) >= self.opt.refine_starts or not np.isfinite(ga.val[i]):
                break
            if all(np.max(np.abs(ga.X[i] - ga.X[j]) / span) > 0.25 for j in starts):
                starts.append(i)
        return starts, order

    BASIN_EVERY = 3          # generations over which the stop rules measure the best's move (and between checks)
    BASIN_MOVE = 0.03        # the best moved less than this share of the search box meanwhile

    def _basin_found(self) -> bool:
        """Stop the GA early in the many-facet regime, once its best has settled in a basin.

        When the objective's ESS at the GA's best (at T = 0, on the current sample set) is
        below ``slice_below_ess`` of N, the joint slice sampler will take over: it needs a
        point in the basin, not the GA's ranking by an estimator with a few effective draws
        (measured at 1000 contacts: ESS 1-4 of 16, and the sampler recovers from a GA best
        11 mm and 14 mrad off).  Settled: the best moved less than ``BASIN_MOVE`` of the
        box since ``BASIN_EVERY`` generations before (and when the annealing ends).  That is
        checked every generation with ``MANY_FACETS`` links or more, else every
        ``BASIN_EVERY`` generations (the schedule the regime below was measured with).  The
        rule is off unless ``posterior_sampler`` is auto.
        """
        from .posterior import MANY_FACETS
        if self.opt.posterior_sampler != "auto" or self.repair is not None or self.model.dl == 0:
            return False
        ga = self.ga
        assert ga.val is not None, "checked during the annealing, after the initialisation"
        if not np.any(np.isfinite(ga.val)):       # nothing to settle on (nanargmax would raise)
            return False
        x_best = ga.X[int(np.nanargmax(ga.val))]
        seen = self._best_seen
        prev = seen.get(ga.generation - self.BASIN_EVERY)
        seen[ga.generation] = x_best.copy()
        for g in [g for g in seen if g <= ga.generation - self.BASIN_EVERY]:
            del seen[g]
        # with many facets every generation (measured, 1000 contacts, sessions 2000-2019: 1.75
        # generations fewer on average, 0-11, ~0.3 s of GA CPU a solve; the GA's best then as
        # far off at the median, 24 mm or mrad, but up to 63 where it was 40: joint_reference
        # relinearises until its mean settles)
        every = 1 if self.model.n_cycles() >= MANY_FACETS else self.BASIN_EVERY
        if ga.phase == "anneal" and ga.generation % every:
            return False
        span = self.space.hi - self.space.lo
        settled = ga.phase != "anneal" or (prev is not None and np.all(np.abs(x_best - prev) < self.BASIN_MOVE * span))
        if not settled:
            return False
        # the ESS (a T = 0 evaluation, ~10 % of a calibration's GA when done at every check)
        # only once the best has settled: the same decision
        ess = float(self.objective(x_best[None], 0.0).ess[0])
        if ess >= self.opt.slice_below_ess * self.objective.n:
            return False
        self._ga_stop = (f"stopped at generation {ga.generation} (T={ga.T:.3g}): objective ESS {ess:.1f} of "
                         f"{self.objective.n} at the GA's best, which moved < {self.BASIN_MOVE:.0%} of the box "
                         f"in {self.BASIN_EVERY} generations; the joint slice sampler takes over")
        return True

    SETTLE_T = 1.0           # the settled-best stop applies below this temperature

    def _settled(self) -> bool:
        """Stop the annealing once T < ``SETTLE_T`` and the GA's best has stopped moving.

        Over-determined problems only (no repair; IK keeps its full schedule: its basins
        are far apart and the GA must keep several).  Measured on the paper calibration:
        the best's log value plateaus near T = 1 (~65 at N = 16), the remaining ~10
        annealing and 3 sample-growth generations (a third of the GA's evaluations)
        leave it there, and the refinement (+6 log units from there) does the converging.
        Checked every ``BASIN_EVERY`` generations: the best moved less than ``BASIN_MOVE``
        of the search box since the last check.  ``ga_settle`` off: the full schedule.
        """
        ga = self.ga
        if not self.opt.ga_settle or self.repair is not None or ga.T >= self.SETTLE_T \
                or ga.generation % self.BASIN_EVERY:
            return False
        assert ga.val is not None, "checked during the annealing, after the initialisation"
        x_best = ga.X[int(np.nanargmax(ga.val))].copy()
        prev, self._settle_seen = self._settle_seen, x_best
        span = self.space.hi - self.space.lo
        if prev is None or not np.all(np.abs(x_best - prev) < self.BASIN_MOVE * span):
            return False
        self._ga_stop = (f"stopped at generation {ga.generation} (T={ga.T:.3g}): the GA's best moved < "
                         f"{self.BASIN_MOVE:.0%} of the box in {self.BASIN_EVERY} generations; the refinement takes over")
        return True

    def _probe(self) -> None:
        """Measure the objective's ESS at the GA's best and choose the posterior sampler.

        The importance posterior (in X, weights from the Monte Carlo objective) needs an
        objective whose inner ESS is healthy; with many contacts it is not (ESS ~3 of 64 at
        1000 contacts), and the joint elliptical slice sampler over (X, L), which needs no
        estimate of ``I(X)``, is used instead; the refinement is then skipped too (its
        quadratic fits would chase the same noise).
        """
        x_best, _, _ = self.ga.best()
        self.objective.resample(self.opt.n_posterior)
        est = self.objective(x_best[None], 0.0)
        self._probe_ess = float(est.ess[0])
        choice = self.opt.posterior_sampler
        if choice == "auto":
            weak = self._probe_ess < self.opt.slice_below_ess * self.objective.n
            choice = "slice" if (weak and self.repair is None and self.model.dl > 0) else "importance"
        self._sampler = choice

    def _refine(self) -> None:
        from .refine import RefineResult, refine
        self._probe()
        ga = self.ga
        starts, order = self._starts()
        assert ga.val is not None and ga.se is not None, "ga.best() in _probe evaluated them"
        if self._sampler == "slice":
            x = ga.X[starts[0]].copy()
            self._refined = RefineResult(x, float(ga.val[starts[0]]), float(ga.se[starts[0]]),
                                         np.diag((self.space.hi - self.space.lo) ** 2 / 12.0), 0, 0, [])
            self._refine_starts = 1
            return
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
            # reported per start (GA value and s.e., refined, compared): on the two-arm IK the two starts'
            # GA values differ by less than one s.e. in 11 of 12 seeds and either can win the comparison,
            # so a rule skipping a start far below the best would not fire there (measured, not adopted)
            self._refine_info = {"ga": [[float(ga.val[i]), float(ga.se[i])] for i in starts],
                                 "refined": [[float(r.log_value), float(r.log_se)] for r in results],
                                 "compared": [float(a) for a in v], "evaluations": [int(r.evaluations) for r in results]}
            results = [results[int(np.argmax(v))]] + [r for k, r in enumerate(results) if k != int(np.argmax(v))]
        self._refined = results[0]
        self._refine_starts = len(results)

    def _task_curvature(self) -> int:
        """Complete the refinement's curvature across a redundant task's manifold; returns its redundancy."""
        from .posterior import laplace_cov_on_task
        r = self._refined
        if self.repair is None:
            return 0
        basis = self.repair.tangent(r.x)
        lc = laplace_cov_on_task(self.model, r.x, r.cov, basis)
        if lc is not None:
            r.cov = lc
        return int(basis.shape[1])

    def _importance(self, sample: bool) -> PosteriorSample:
        """Adaptive importance sample in X (or a degenerate one at the refined point when not sampling)."""
        from .posterior import sample_posterior
        r = self._refined
        try:
            if not sample:
                raise RuntimeError("not sampled")
            return sample_posterior(self.objective, r.x, r.cov, self.space.lo, self.space.hi, self.rng,
                                    n=self.opt.posterior_draws, rounds=self.opt.posterior_rounds)
        except RuntimeError:
            return self._degenerate()

    def _degenerate(self) -> PosteriorSample:
        """No usable posterior draws: the refined point alone (intervals from the curvature, with a warning)."""
        from .posterior import PosteriorSample
        r = self._refined
        ps = PosteriorSample(r.x[None], np.zeros(1), 0)
        ps.history, ps.all_X, ps.all_logG = [0.0], r.x[None], np.array([r.log_value])
        ps.ess = 0.0
        return ps

    def _slice(self) -> PosteriorSample:
        from .posterior import slice_posterior
        try:
            return slice_posterior(self.objective, self._refined.x, self.space.lo, self.space.hi, self.rng,
                                   chains=self.opt.slice_chains, n_iter=self.opt.slice_iterations,
                                   burn=self.opt.slice_burn)
        except RuntimeError:
            # no starting state with non-zero density (an infeasible problem: no X and L meet every
            # law): the result then says its MAP has zero probability (success: false)
            return self._degenerate()

    def _candidates(self, ps: PosteriorSample) -> tuple[list, list]:
        """MAP candidates (names, points or None)."""
        from .refine import quadratic_mode
        r, lo, hi = self._refined, self.space.lo, self.space.hi
        inside_mean = ps.mean if np.all((ps.mean >= lo) & (ps.mean <= hi)) else None
        if self._sampler == "slice":
            # the objective cannot rank points here (its ESS is what sent us to the slice
            # sampler): the posterior mean of the joint samples is the estimate
            return ["posterior mean (joint slice samples)"], [np.clip(ps.mean, lo, hi)]
        # the refined point, the mode of a quadratic fitted to all posterior draws and the
        # posterior mean compete on one fresh sample set (common random numbers make their
        # comparison much sharper than each value's own s.e.)
        mode = quadratic_mode(ps.all_X, ps.all_logG, ps.mean, ps.cov, lo, hi)
        names = ["refinement", "quadratic fit to the posterior draws", "posterior mean"]
        cands = [r.x, mode, inside_mean]
        if self.repair is not None:
            # redundant task: the MAP lies within the estimator's noise of the nominal task
            # manifold (the task residual costs r^2/S while the precision term changes
            # slowly along it), so report the best candidate projected onto it
            names = [n + " (on the task manifold)" for n in names]
            cands = [self.repair(np.clip(c, lo, hi)[None])[0] if c is not None else None for c in cands]
        return names, cands

    def _sample_posterior(self) -> None:
        from .objective import LogEstimate
        redundancy = self._task_curvature()
        # a strongly redundant task (two arms: 7 free directions) has a broad, flat
        # posterior along its solutions that importance sampling cannot cover with a few
        # hundred draws: curvature intervals (bounded by the joint limits) instead
        sample = self.opt.posterior == "on" or (self.opt.posterior == "auto" and redundancy <= 3)
        if sample and self._sampler == "slice":
            ps = self._slice()
        else:
            self.objective.resample(self.opt.n_posterior)
            ps = self._importance(sample)
            if sample and ps.ess < self.opt.min_posterior_ess and self.repair is None and self.model.dl > 0 \
                    and self.opt.posterior_sampler == "auto":
                self._sampler = "slice"            # the importance posterior degenerated: sample jointly
                ps = self._slice()
        names, cands = self._candidates(ps)
        keep = [i for i, c in enumerate(cands) if c is not None]
        obj = self.objective
        obj.resample(self.opt.n_final)
        est = obj(np.stack([cands[i] for i in keep]), 0.0)
        k = int(np.argmax(est.log_value))
        x_map = cands[keep[k]]
        final = LogEstimate(est.log_value[k:k + 1], est.log_se[k:k + 1], est.ess[k:k + 1], est.n, est.mode)
        std, ci95, corr, cov, warnings, notes = self._intervals(ps, x_map, sample, redundancy)
        if final.ess[0] < 10:
            warnings.append(f"Monte Carlo ESS at the MAP is {final.ess[0]:.1f}: its log posterior is unreliable")
        self.result = self._result(ps, x_map, final, std, ci95, corr, cov, warnings, notes)
        self.result.diagnostics.update({
            "map_from": names[keep[k]],
            "map_candidates": {names[i]: float(v) for i, v in zip(keep, est.log_value)}})

    def _intervals(self, ps: PosteriorSample, x_map: np.ndarray, sample: bool,
                   redundancy: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[str], list[str]]:
        """Summaries from the samples, or from the curvature when they are too few (with a warning or note)."""
        from .posterior import positive_definite
        warnings: list[str] = []
        notes: list[str] = []
        std, ci95, corr, cov = ps.std, ps.ci95, ps.corr, ps.cov
        if ps.ess >= self.opt.min_posterior_ess:
            return std, ci95, corr, cov, warnings, notes
        # too few effective draws for sample quantiles: report the curvature (Laplace)
        # intervals instead, and say so
        if sample:
            warnings.append(f"posterior sampling degenerate ({self._sampler}: ESS {ps.ess:.1f} < "
                            f"{self.opt.min_posterior_ess}); intervals from the local curvature")
        else:
            notes.append(f"the task leaves {redundancy} directions of the unknowns free: the posterior is "
                         "broad along its solutions; intervals from the local curvature, bounded by the limits")
        lo, hi = self.space.lo, self.space.hi
        cov = positive_definite(ps.reference[1][:self.model.dx, :self.model.dx] if hasattr(ps, "reference")
                                else self._refined.cov)
        std = np.sqrt(np.maximum(np.diag(cov), 0.0))
        ci95 = np.clip(np.stack([x_map - 1.96 * std, x_map + 1.96 * std], axis=1), lo[:, None], hi[:, None])
        std = np.minimum(std, (hi - lo) / np.sqrt(12.0))
        s = np.where(std > 0, std, 1.0)
        return std, ci95, cov / np.outer(s, s), cov, warnings, notes

    def _result(self, ps: PosteriorSample, x_map: np.ndarray, final: LogEstimate, std: np.ndarray, ci95: np.ndarray,
                corr: np.ndarray, cov: np.ndarray, warnings: list[str], notes: list[str]) -> SolveResult:
        from .result import SolveResult
        m, obj, r = self.model, self.objective, self._refined
        ok = bool(np.isfinite(final.log_value[0]))
        prior_ess = obj.prior_ess(x_map, 0.0) if m.dl else float(obj.n)
        diag = {
            "warnings": warnings, "notes": notes,
            "sampler": obj.mode, "ess_at_map": float(final.ess[0]), "n_final": int(final.n),
            "prior_ess_at_map": float(prior_ess),
            "posterior_sampler": "elliptical slice (joint X, L)" if self._sampler == "slice" else "importance",
            "objective_ess_at_ga_best": self._probe_ess, "posterior_ess": float(ps.ess),
            "posterior_ess_rounds": getattr(ps, "history", []),
            "ga_generations": int(self.ga.generation), "initial_temperature": self.ga.T0,
            "repair": self.repair is not None,
            "intervals_from": "posterior samples" if ps.ess >= self.opt.min_posterior_ess else "local curvature",
            "ga_best_log": float(self.ga.best()[1]) if self.ga.val is not None else None,
            "refine_iterations": int(r.iterations), "refine_history": [float(v) for v in r.history],
            "refine_starts": int(self._refine_starts),
            "refine_start_values": getattr(self, "_refine_info", None),
            "stage_seconds": {k: round(v, 3) for k, v in self._stage_seconds.items()},
            "ga_stop": self._ga_stop if self.ga.phase != "done" else "schedule complete",
            **{k: v for k, v in obj.diagnostics().items() if k == "arc_model"},
        }
        if self._sampler == "slice" and hasattr(ps, "slice"):
            sc = ps.slice
            diag["slice"] = {"chains": int(sc.samples.shape[1]), "iterations": int(sc.samples.shape[0]),
                             "evaluations": int(sc.evaluations), "stuck": int(sc.stuck),
                             "ess": [float(v) for v in sc.ess[:m.dx]],
                             "ridge_acceptance": [float(a) for a in ps.ridge_acceptance],
                             "ensemble_acceptance": [float(a) for a in ps.ensemble_acceptance],
                             "reference": dict(ps.reference_report)}
        return SolveResult(
            problem=self.problem, seed=self.opt.seed, success=ok,
            message="ok" if ok else "the MAP has zero estimated probability",
            x=x_map, names=list(m.x_names), units=[v.unit for v in m.x_vars],
            log_posterior=float(final.log_value[0]), log_posterior_se=float(final.log_se[0]),
            mean=ps.mean, std=std, ci95=ci95, corr=corr, cov=cov,
            samples=ps.resample(self.rng, self.opt.keep_samples),
            nfev=int(obj.evaluations), draws=int(obj.draws),
            history=[h.as_dict() for h in self.ga.history],
            complexity=m.graph.complexity(), solve_seconds=0.0, diagnostics=diag)

    def run(self, callback: Optional[Callable[[Progress], None]] = None,
            should_stop: Optional[Callable[[], bool]] = None) -> SolveResult:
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


def solve(graph: Any, options: Optional[SolverOptions] = None, callback: Optional[Callable[[Progress], None]] = None,
          should_stop: Optional[Callable[[], bool]] = None, problem: str = "") -> SolveResult:
    """Solve the problem of a :class:`~.graph.KinematicGraph` (GA, refinement, posterior).

    Parameters
    ----------
    graph : KinematicGraph or Model
    options : SolverOptions, optional
        Defaults: ``SolverOptions()`` (``config/solver.yaml``).
    callback : callable, optional
        Called with each step's :class:`~.genetic.Progress`.
    should_stop : callable, optional
        Polled after each step; returning True raises :class:`Cancelled`.
    problem : str
        Name recorded in the result.

    Returns
    -------
    SolveResult
        ``x`` (dx,), ``std`` (dx,), ``ci95`` (dx, 2), ``corr`` and ``cov`` (dx, dx),
        ``samples`` (keep_samples, dx), ``diagnostics`` (which posterior sampler was
        used and why, ESS, stage timings, warnings).
    """
    t = time.perf_counter()
    solver = Solver(graph, options, problem=problem)
    res = solver.run(callback, should_stop)
    res["solve_seconds"] = time.perf_counter() - t
    return res
