"""The solver's result: MAP with its uncertainty, like scipy's ``OptimizeResult``."""

import math
from typing import Any, Mapping, Optional


class OptimizeResult(dict):
    """A dict with attribute access, as ``scipy.optimize.OptimizeResult``.

    Defined here because importing ``scipy.optimize`` costs ~0.15 s of every start-up
    (``bayes-cad check`` needs none of it).
    """

    def __getattr__(self, name: str) -> Any:
        try:
            return self[name]
        except KeyError as exc:
            raise AttributeError(name) from exc

    __setattr__ = dict.__setitem__
    __delattr__ = dict.__delitem__

    def __dir__(self) -> list[str]:
        return list(self.keys())

    def __repr__(self) -> str:
        if not self:
            return f"{type(self).__name__}()"
        width = max(map(len, self.keys())) + 1
        return "\n".join(f"{k.rjust(width)}: {v!r}" for k, v in sorted(self.items()))


def _num(v: Any) -> Optional[float]:
    """JSON-safe float (None for NaN/inf)."""
    v = float(v)
    return v if math.isfinite(v) else None


class SolveResult(OptimizeResult):
    """Result of :func:`~bayes_cad_ros.core.solver.solve`.

    Attributes (dict keys): ``x`` (MAP), ``names``, ``units``, ``log_posterior`` and
    ``log_posterior_se`` (at the MAP, fresh samples), ``mean``, ``std``, ``ci95``
    (dx, 2), ``corr``, ``samples`` (equally weighted posterior draws), ``nfev``
    (individual evaluations of the objective), ``draws`` (Monte Carlo samples),
    ``history`` (one dict per GA step), ``complexity``, ``solve_seconds``, ``success``,
    ``message``, ``diagnostics``, ``seed``, ``problem``.
    """

    # the keys callers read as attributes (for type checkers; the values live in the dict)
    success: bool
    message: str
    x: Any
    names: list
    units: list
    std: Any
    ci95: Any
    samples: Any
    diagnostics: dict

    def parameter(self, name: str) -> dict[str, Any]:
        """Summary dict of one parameter by name."""
        j = self.names.index(name)
        return {"name": name, "unit": self.units[j], "map": float(self.x[j]), "mean": float(self.mean[j]),
                "std": float(self.std[j]), "ci95": [float(self.ci95[j, 0]), float(self.ci95[j, 1])]}

    def as_dict(self, samples: int = 100) -> dict[str, Any]:
        """Return the documented JSON document (see README, "Result JSON")."""
        out = {
            "problem": self.get("problem", ""),
            "success": bool(self.success),
            "message": self.message,
            "seed": self.get("seed"),
            "parameters": [self.parameter(n) for n in self.names],
            "log_posterior": _num(self.log_posterior),
            "log_posterior_se": _num(self.log_posterior_se),
            "correlation": [[_num(v) for v in row] for row in self.corr],
            "complexity": dict(self.complexity),
            "solve_seconds": float(self.solve_seconds),
            "evaluations": int(self.nfev),
            "draws": int(self.draws),
            "samples": [[float(v) for v in row] for row in self.samples[:samples]],
            "history": [{k: (_num(v) if isinstance(v, float) else v) for k, v in h.items()} for h in self.history],
            "diagnostics": self.get("diagnostics", {}),
        }
        for key in ("precision", "frames", "extra"):
            if key in self:
                out[key] = self[key]
        return out

    def table(self) -> str:
        """Return a plain-text table of the parameters."""
        lines = [f"{'parameter':<14}{'unit':<6}{'MAP':>14}{'std':>12}{'95% interval':>30}"]
        for n in self.names:
            p = self.parameter(n)
            lines.append(f"{n:<14}{p['unit']:<6}{p['map']:>14.6f}{p['std']:>12.6f}"
                         f"   [{p['ci95'][0]:>12.6f}, {p['ci95'][1]:>12.6f}]")
        lines.append(f"log posterior {self.log_posterior:.3f} +- {self.log_posterior_se:.3f} (MC s.e.)")
        return "\n".join(lines)


def complexity_table(ours: Mapping[str, Any], paper: Mapping[str, Any], seconds: Optional[float] = None,
                     paper_label: str = "paper") -> str:
    """Our complexity report beside the paper's table.

    Parameters
    ----------
    ours, paper : mappings
        ``integration_dim``, ``optimization_dim``, ``cycles``, ``frames``,
        ``inequality_constraints`` (and ``seconds`` in ``paper`` when ``seconds`` is given).
    seconds : float, optional
        Our computation time.
    paper_label : str

    Returns
    -------
    str
    """
    rows = [("integration space dimension", "integration_dim"), ("optimization space dimension", "optimization_dim"),
            ("number of cycles", "cycles"), ("number of frames", "frames"),
            ("inequality constraints", "inequality_constraints")]
    lines = [f"{'':<32}{'ours':>10}{paper_label:>12}"]
    for label, key in rows:
        lines.append(f"{label:<32}{ours[key]:>10}{paper[key]:>12}")
    if seconds is not None:
        lines.append(f"{'computation time (s)':<32}{seconds:>10.2f}{paper['seconds']:>12.1f}")
    return "\n".join(lines)
