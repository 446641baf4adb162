"""The GA evaluates each distinct child once: same run as evaluating every child, fewer evaluations."""

import numpy as np

from bayes_cad_ros.core.genetic import GAOptions, GeneticAlgorithm, SearchSpace
from bayes_cad_ros.core.model import Model
from bayes_cad_ros.core.objective import Objective
from test_genetic import two_unknowns_model


class EveryChild(GeneticAlgorithm):
    """The plain generation: every child evaluated (parents with them when the stage changed)."""

    def _evaluate_kids(self, kids, Xk):
        P = len(self.X)
        if self._stale:
            v, s = self._evaluate(np.concatenate([self.X, Xk]))
            self.val, self.se = v[:P], s[:P]
            self._stale = False
            return v[P:], s[P:]
        return self._evaluate(Xk)


def run(cls):
    model = Model(two_unknowns_model())
    rng = np.random.default_rng(0)
    obj = Objective(model, rng, n_samples=8)
    ga = cls(obj, SearchSpace.from_model(model), GAOptions(population=40, n0=8, n_max=32), rng)
    while not ga.done:
        ga.step()
    return ga, obj


def test_duplicate_children_take_their_copies_values():
    ga, obj = run(GeneticAlgorithm)
    ref, ref_obj = run(EveryChild)
    np.testing.assert_array_equal(ga.pop, ref.pop)
    np.testing.assert_allclose(ga.val, ref.val, rtol=0, atol=1e-12)
    assert ga.generation == ref.generation
    assert obj.evaluations < ref_obj.evaluations          # converged populations breed copies
