"""Load (or compile) every numba kernel before the first solve that would pay for it.

:mod:`.kernels` and :mod:`.chain_kernel` compile lazily, at their first call, one
specialisation per set of argument types; a call with other types compiles another.  The
chain kernels are warmed on a small model of their own (every model's frame table has the
same array types), which needs :mod:`.model`: so this sits above the three modules.
Callers: the node's solver process once it is ready, ``dev.sh`` once per install.
"""

from __future__ import annotations

import math
import time

import numpy as np

from . import chain_kernel, kernels
from .distributions import Gaussian, Uniform
from .geometry import Face
from .graph import KinematicGraph, Link
from .model import Model
from .robots import REVOLUTE, ChainJoint, SerialChain


def warm() -> float:
    """Load or compile all kernels now; returns the seconds it took (0 work when numba is off).

    ~1 s from numba's on-disk cache; after the sources changed, the compile (~10-25 s here).
    """
    t = time.perf_counter()
    kernels.warm()
    if chain_kernel.available():
        _warm_chains()
    return time.perf_counter() - t


def _small_arm() -> Model:
    """Build a two-joint revolute arm (uncertain zeros) whose tool face must lie on a fixed face."""
    joints = [ChainJoint(f"j{i}", REVOLUTE, origin=(0.1, 0, 0.2, 0.5 * i, 0, 0), zero_prior=Gaussian(0.0, 0.01))
              for i in range(2)]
    g = KinematicGraph("world")
    q = [g.add_unknown(f"q{i}", Uniform(-2.0, 2.0), unit="rad") for i in range(2)]
    arm = SerialChain("arm", joints, tool=(0, 0, 0.1, 0, 0, 0))
    tool = arm.add_to_graph(g, "a", q, zero_vars=arm.declare_zeros(g))
    base, probe = Face.rectangle("base", 0.1, 0.1), Face.rectangle("probe", 0.02, 0.02)
    g.attach("world", base, Link("world/base", pose={"tx": 0.3, "tz": 0.2}))
    g.attach(tool, probe, Link("tool/probe", pose={"ry": math.pi}))
    g.attach(base, probe, Link("contact", laws={"tz": Gaussian(0.0, 1e-3), "rx": Gaussian(0.0, 0.01),
                                                "ry": Gaussian(0.0, 0.01)}))
    return Model(g)


def _warm_chains() -> None:
    """Call the objective's frame kernel and the repair's closing-twist kernel once each."""
    model = _small_arm()
    model.jit = True
    X = np.full((2, model.dx), 0.1)
    L0 = model.l_moments()[0][None, None, :]
    model.frames(X, np.repeat(L0, 2, axis=1))
    model.repair_jacobian(X, L0)
