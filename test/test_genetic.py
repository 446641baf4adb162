"""The GA stepper: coding, schedule, determinism, and that it finds a known optimum."""

import numpy as np
import pytest

from bayes_cad_ros.core.distributions import Fixed, Gaussian, Uniform
from bayes_cad_ros.core.genetic import GAOptions, GeneticAlgorithm, SearchSpace
from bayes_cad_ros.core.graph import KinematicGraph, Link
from bayes_cad_ros.core.model import Model
from bayes_cad_ros.core.objective import Objective
from bayes_cad_ros.core.solver import Cancelled, Solver, SolverOptions, solve


def test_coding_resolution_and_gray_neighbours():
    sp = SearchSpace(["x", "a"], [0.8, 0.0], [1.0, 2 * np.pi], [1e-6, 1e-4])
    assert list(sp.bits) == [18, 16]       # the paper: 16 bits for 0..2pi at 1e-4 rad
    X = np.array([[0.9, 1.0], [0.812345, 6.0]])
    np.testing.assert_allclose(sp.decode(sp.encode(X)), X, atol=np.max(sp.resolution))
    k = np.arange(1000, 1100)
    codes = sp.encode(np.c_[0.8 + k * sp.resolution[0], np.zeros(len(k))])
    hamming = np.sum(codes[1:] != codes[:-1], axis=1)
    assert np.all(hamming == 1)            # neighbouring values differ by one bit (Gray code)


def two_unknowns_model():
    """Unknowns x, y; a free offset a ~ N(0, 0.01); the closing law puts B at (0.3 + a, -0.2)."""
    g = KinematicGraph()
    g.add_unknown("x", Uniform(-1, 1))
    g.add_unknown("y", Uniform(-1, 1))
    g.add_free("a", Gaussian(0.0, 0.01), unit="m")
    g.attach("world", "A", Link("wa", pose={"tx": 0.3, "ty": -0.2}))
    g.attach("A", "A2", Link("aa", pose={"tx": "a"}))
    g.attach("world", "B", Link("wb", pose={"tx": "x", "ty": "y"}))
    free = Uniform(-np.pi, np.pi)
    laws = {"tx": Gaussian(0, 0.005), "ty": Gaussian(0, 0.005), "tz": Fixed(0.0), "rx": free, "ry": free, "rz": free}
    g.attach("A2", "B", Link("close", laws=laws))
    return g


def test_schedule_phases_temperature_and_sample_count():
    model = Model(two_unknowns_model())
    rng = np.random.default_rng(0)
    opts = GAOptions(population=40, n0=8, n_max=32, nc2=2)
    ga = GeneticAlgorithm(Objective(model, rng, n_samples=8), SearchSpace.from_model(model), opts, rng)
    hist = []
    while not ga.done:
        hist.append(ga.step())
    phases = [p.phase for p in hist]
    assert phases[0] == "init" and phases[-1] == "done"
    anneal = [p for p in hist if p.phase == "anneal"]
    T = [p.temperature for p in anneal]
    assert ga.T0 > 0 and T[0] == pytest.approx(ga.T0)
    np.testing.assert_allclose(T[1:], np.array(T[:-1]) * opts.alpha)          # T *= alpha each nc1 = 1 step
    assert min(T) >= opts.t_eps
    Ns = [p.n_samples for p in hist if p.phase in ("augment", "done")]
    assert Ns[0] == 8 and Ns[-1] == 32 and sorted(Ns) == Ns                     # N *= beta up to N_max
    assert all(p.temperature == 0.0 for p in hist if p.phase in ("augment", "done"))
    with pytest.raises(RuntimeError, match="done"):
        ga.step()


def test_ga_is_deterministic_for_a_seed():
    g = two_unknowns_model()
    a = solve(g, SolverOptions(seed=3, ga=GAOptions(population=30, n_max=16)))
    b = solve(g, SolverOptions(seed=3, ga=GAOptions(population=30, n_max=16)))
    np.testing.assert_array_equal(a.x, b.x)
    assert a.log_posterior == b.log_posterior
    c = solve(g, SolverOptions(seed=4, ga=GAOptions(population=30, n_max=16)))
    assert not np.array_equal(a.x, c.x)


def test_solver_finds_the_known_optimum_with_uncertainty():
    res = solve(two_unknowns_model(), SolverOptions(seed=1))
    # posterior of (x, y): N((0.3, -0.2), diag(0.01^2 + 0.005^2, 0.005^2))
    np.testing.assert_allclose(res.x, [0.3, -0.2], atol=2e-3)
    sd = np.array([np.hypot(0.01, 0.005), 0.005])
    np.testing.assert_allclose(res.std, sd, rtol=0.25)
    assert np.all((res.ci95[:, 0] < res.x) & (res.x < res.ci95[:, 1]))
    np.testing.assert_allclose(res.ci95[:, 1] - res.ci95[:, 0], 2 * 1.96 * sd, rtol=0.3)
    d = res.as_dict()
    assert [p["name"] for p in d["parameters"]] == ["x", "y"]
    assert d["complexity"]["optimization_dim"] == 2 and d["complexity"]["integration_dim"] == 1


def test_solver_stepper_reports_progress_and_can_be_cancelled():
    s = Solver(two_unknowns_model(), SolverOptions(seed=0))
    seen = []
    with pytest.raises(Cancelled):
        s.run(callback=seen.append, should_stop=lambda: len(seen) >= 5)
    assert len(seen) == 5 and all(np.isfinite(p.temperature) for p in seen)


def test_bad_options_are_refused_with_their_name():
    with pytest.raises(ValueError, match="alpha"):
        GAOptions(alpha=1.5).validate()
    with pytest.raises(ValueError, match=r"solver\.ga: unknown option\(s\) \['popsize'\]"):
        SolverOptions.from_dict({"ga": {"popsize": 10}})
    with pytest.raises(ValueError, match=r"solver: unknown option\(s\) \['speed'\]"):
        SolverOptions.from_dict({"speed": 1})


def _population_sizes(shrink_below, repair=None):
    """(T, population) before each annealing generation of the two-unknowns problem (population 80)."""
    model = Model(two_unknowns_model())
    rng = np.random.default_rng(0)
    opts = GAOptions(population=80, augment_population=50, shrink_below=shrink_below)
    ga = GeneticAlgorithm(Objective(model, rng, n_samples=8), SearchSpace.from_model(model), opts, rng, repair=repair)
    sizes = []
    while ga.phase != "augment":
        if ga.phase == "anneal":
            sizes.append((ga.T, len(ga.X)))
        ga.step()
    return ga.T0, sizes, len(ga.X)


def test_annealing_keeps_the_best_half_once_the_temperature_is_low():
    """``shrink_below``: from T < share x T0 the annealing runs on the best ``augment_population``.

    Off (0) or with a repair operator (redundant tasks) the whole population anneals.
    """
    T0, sizes, last = _population_sizes(0.6)
    assert sizes[0] == (T0, 80) and last == 50
    assert all(n == (80 if T >= 0.6 * T0 else 50) for T, n in sizes[1:])
    assert any(n == 50 for _, n in sizes) and any(n == 80 for _, n in sizes)
    for kw in ({"shrink_below": 0.0}, {"shrink_below": 0.6, "repair": lambda X: X}):
        _, sizes, last = _population_sizes(**kw)
        assert {n for _, n in sizes} == {80} and last == 50             # the sample-growth phase still shrinks
    with pytest.raises(ValueError, match="shrink_below"):
        GAOptions(shrink_below=1.0).validate()


class _ThresholdObjective:
    """Stub objective: individual i is null below T = i; its log value is -i / max(T, 1e-9)."""

    n, mode = 8, "prior"

    def __init__(self):
        self.calls = 0

    def resample(self, n=None):
        return self

    def __call__(self, X, T):
        self.calls += 1
        v = np.where(T >= X[:, 0], -X[:, 0] / max(T, 1e-9), -1e9)

        class Est:
            log_value, log_se = v, np.zeros(len(v))
        return Est


def test_initialisation_gallop_finds_the_round_by_round_temperature():
    """The galloped temperature search lands on the grid point that stepping one round at a time reaches."""
    space = SearchSpace(["x"], [0.0], [40.0], [1e-3])
    opts = GAOptions(population=20, init_spread=0.0)
    ga = GeneticAlgorithm(_ThresholdObjective(), space, opts, np.random.default_rng(0))
    temps = ga._grid(ga._null_step, 0)
    for share in (0.3, 0.5, 0.9):
        k, (v, _) = ga._gallop(temps, lambda v: np.mean(v < -1e8) <= share)
        first = next(j for j, T in enumerate(temps) if np.mean(ga.X[:, 0] > T) <= share)
        assert k == first
        assert ga.obj.calls <= 4 * np.log2(first + 2) + 2 and np.mean(v < -1e8) <= share
        ga.obj.calls = 0
    np.testing.assert_allclose(temps[:20], 0.5 * np.arange(1, 21))             # the paper's T += dT first
    np.testing.assert_allclose(temps[20:23], 10.0 * 1.25 ** np.arange(1, 4))   # then x1.25


def test_settled_best_stops_the_annealing_and_the_result_is_the_same(paper_graph, truth):
    """Once T < 1 and the GA's best stopped moving, the refinement takes over (saying so); same accuracy.

    The paper's calibration (the full schedule's figures: 2 mm / 5 mrad, truth in every interval).
    """
    short = solve(paper_graph, SolverOptions(seed=1))
    full = solve(paper_graph, SolverOptions(seed=1, ga_settle=False))
    stop = short.diagnostics["ga_stop"]
    assert "refinement takes over" in stop and float(stop.split("T=")[1].split(")")[0]) < 1.0
    assert full.diagnostics["ga_stop"] == "schedule complete"
    assert short.diagnostics["ga_generations"] < full.diagnostics["ga_generations"]
    for res in (short, full):
        err = np.abs(res.x - truth)
        assert np.all(err[[0, 1, 3, 4, 5]] < 2e-3) and err[2] < 5e-3
        assert np.all((res.ci95[:, 0] <= truth) & (truth <= res.ci95[:, 1]))
    # two MAPs within the posterior's width of each other: log densities within ~0.5 plus the s.e.
    assert abs(short.log_posterior - full.log_posterior) < 3 * np.hypot(short.log_posterior_se, full.log_posterior_se) + 0.5
    with pytest.raises(ValueError, match="ga_settle"):
        SolverOptions(ga_settle="yes").validate()


class _FakeGA:
    """The GA state that ``Solver._basin_found`` reads: its best individual's position per generation."""

    def __init__(self, x: np.ndarray) -> None:
        self.phase, self.generation, self.T = "anneal", 0, 10.0
        self.X, self.val = x[None], np.zeros(1)


@pytest.mark.parametrize("n_contacts", [1000, 100])
def test_many_facet_basin_rule_is_checked_every_generation(n_contacts):
    """With MANY_FACETS links or more the settled-best stop is checked every generation, else every third.

    Both against the best ``BASIN_EVERY`` generations before: a best that jumps at generation 2
    and then stays is settled at generation 5 with 1000 contacts, at generation 6 (the next
    multiple of 3, the schedule the 100-contact regime was measured with) with 100.
    """
    from bayes_cad_ros.benchmarks.common import TRUTH
    from bayes_cad_ros.problems import calibration as cal
    contacts, _ = cal.random_session(np.random.default_rng(2001), n_contacts)
    solver = Solver(cal.build_graph(contacts), SolverOptions(seed=0))
    span = solver.space.hi - solver.space.lo
    far = np.clip(TRUTH + 0.1 * span, solver.space.lo, solver.space.hi)
    fired = []
    for gen, x in enumerate([far] + [TRUTH] * 6, start=1):
        solver.ga = _FakeGA(np.asarray(x, dtype=float))
        solver.ga.generation = gen
        fired.append(solver._basin_found())
        if fired[-1]:
            break
    assert len(fired) == (5 if n_contacts >= 200 else 6) and fired[-1] and not any(fired[:-1])
    assert "the joint slice sampler takes over" in solver._ga_stop
