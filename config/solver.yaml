# Default solver options (SI units).  The same keys go under `solver:` in a scene file and
# are the node's `solver.*` parameters.  Values here are the defaults built into
# bayes_cad_ros.core.solver.SolverOptions / bayes_cad_ros.core.genetic.GAOptions.
solver:
  seed: 0
  sampler: auto            # auto | prior | laplace  (auto: prior sampling until its ESS < N/4)
  n_refine: 128            # Monte Carlo samples per individual during the local refinement
  refine_iterations: 10
  refine_points: 0         # design points per refinement iteration (0: 3 x the quadratic's terms)
  refine_starts: 2         # refine from the best individuals of up to this many basins of the final population
  n_posterior: 64          # samples per individual for the posterior draws
  posterior_draws: 300     # draws of the unknowns per importance round
  posterior_rounds: 2
  n_final: 1024            # fresh samples for the MAP's log posterior and its standard error
  keep_samples: 200        # equally weighted posterior samples kept in the result
  min_posterior_ess: 30    # below this the intervals come from the curvature, with a warning
  repair: auto             # nominal-task repair of GA individuals (auto: when the task is redundant, e.g. IK)
  posterior: auto          # sample the posterior of the unknowns (off: intervals from the local curvature)
  posterior_sampler: auto  # auto | importance | slice (auto: slice when the objective's ESS at the GA's best is low)
  slice_below_ess: 0.1     # auto: joint elliptical slice sampling when that ESS < this share of n_posterior
  slice_chains: 48         # slice sampler: chains, kept iterations per chain, burn-in iterations
  slice_iterations: 60
  slice_burn: 20
  time_budget: 0.0         # seconds for the GA (0: no limit); the GA stops early when exceeded
  ga_settle: true          # stop annealing once T < 1 and the GA's best settled (over-determined problems; refinement converges)
  jit: auto                # compiled kernels (numba): auto (IK chains or >= 10 relations) | on | off
  blas_threads: 1          # BLAS threads during a solve (0: the library's default); 1 is faster on small shared machines
  ga:
    population: 100        # paper 4.2.1
    n0: 16                 # N_0, samples per individual while annealing
    n_max: 64              # N_max
    alpha: 0.8             # temperature reduction (paper)
    beta: 2.0              # sample count growth (paper)
    nc1: 1                 # generations per temperature
    nc2: 1                 # generations per sample count
    t_eps: 0.1             # below this T is set to 0
    t_start: 0.0
    dT: 0.5                # initialisation temperature increment (paper's Delta T)
    t_max: 1000000.0
    init_spread: 50.0      # then raise T until max - median log value <= this (0: paper's rule only)
    mutation: 0.2          # paper
    tournament: 2
    init_factor: 1         # draw init_factor x population random individuals, keep the best
    augment_population: 50 # the sample-growth phase keeps the best this many (0: all)
    shrink_below: 0.6      # no repair: the annealing keeps the best augment_population once T < this x T0 (0: off)
