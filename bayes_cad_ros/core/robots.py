"""Serial arms as links of the kinematic graph, with uncertain joint zeros.

A chain is a base pose, joints and a tool pose.  Joint ``i`` is a fixed *origin* pose
``O_i`` (in the previous joint's frame) followed by a motion along or about the local z
axis by ``theta_i = q_i + offset_i + delta_i`` (``q`` the joint reading or unknown,
``delta`` the uncertain joint zero).  Because our rotation order ends with ``Rz``
(:mod:`.poses`), ``O_i @ Rz(theta)`` is the single 6-vector
``(t_O, rx_O, ry_O, rz_O + theta)`` and ``O_i @ Tz(theta)`` has translation
``t_O + theta R_O e_z``: one graph link and one frame per joint, its parameters affine
in ``q`` and ``delta``.

Standard DH (``A_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``) regroups as
``[Rz(theta_1)] [D_1 Rz(theta_2)] ... [D_{n-1} Rz(theta_n)] [D_n tool]`` with
``D = (a, 0, d, alpha, 0, 0)``.  URDF chains (revolute, prismatic, fixed joints with any
axis) are converted in :mod:`bayes_cad_ros.scene.urdf`.
"""

import math

import numpy as np

from .distributions import Gaussian
from .expressions import Expr
from .graph import Link
from .poses import PARAMS, mat, vect

REVOLUTE, PRISMATIC, FIXED = "revolute", "prismatic", "fixed"


class ChainJoint:
    """One joint: origin pose, motion kind, offset, joint-zero prior, limits."""

    def __init__(self, name, kind=REVOLUTE, origin=(0, 0, 0, 0, 0, 0), offset=0.0, zero_prior=None,
                 limits=(-math.pi, math.pi)):
        if kind not in (REVOLUTE, PRISMATIC, FIXED):
            raise ValueError(f"joint {name!r}: kind must be revolute, prismatic or fixed, got {kind!r}")
        self.name = name
        self.kind = kind
        self.origin = np.asarray(origin, dtype=float)
        self.offset = float(offset)
        self.zero_prior = zero_prior if zero_prior is not None else Gaussian(0.0, 0.01 if kind == REVOLUTE else 1e-4)
        lo, hi = limits
        if not lo < hi:
            raise ValueError(f"joint {name!r}: limits need low < high, got {limits}")
        self.limits = (float(lo), float(hi))

    @property
    def zero_sigma(self):
        """Standard deviation of the joint-zero prior."""
        return float(math.sqrt(self.zero_prior.moments()[1]))

    def pose_exprs(self, theta):
        """Return the joint's link parameters for a joint value expression ``theta``."""
        o = self.origin
        pose = dict(zip(PARAMS, (float(v) for v in o)))
        if self.kind == REVOLUTE:
            pose["rz"] = Expr.of(theta) + float(o[5])
        elif self.kind == PRISMATIC:
            axis = mat(o)[:3, 2]
            for k, p in enumerate(("tx", "ty", "tz")):
                pose[p] = Expr.of(theta) * float(axis[k]) + float(o[k])
        return pose

    def transform(self, theta):
        """Return the numeric link transforms for joint values theta: (...,) -> (..., 4, 4)."""
        theta = np.asarray(theta, dtype=float)
        v = np.broadcast_to(self.origin, theta.shape + (6,)).copy()
        if self.kind == REVOLUTE:
            v[..., 5] += theta
            return mat(v)
        T = mat(v)
        if self.kind == PRISMATIC:
            T[..., :3, 3] += theta[..., None] * T[..., :3, 2]
        return T


class SerialChain:
    """A serial arm: base pose (in its parent frame), joints, tool pose after the last joint."""

    def __init__(self, name, joints, base=(0, 0, 0, 0, 0, 0), tool=(0, 0, 0, 0, 0, 0)):
        self.name = name
        self.all_joints = list(joints)
        self.joints = [j for j in self.all_joints if j.kind != FIXED]
        self.base = np.asarray(base, dtype=float)
        self.tool = np.asarray(tool, dtype=float)
        names = [j.name for j in self.all_joints]
        if len(set(names)) != len(names):
            raise ValueError(f"robot {name!r}: joint names must be unique")

    @classmethod
    def from_dh(cls, name, table, base=(0, 0, 0, 0, 0, 0), tool=(0, 0, 0, 0, 0, 0)):
        """From standard DH rows ``dict(name, d, a, alpha, offset, zero_prior, limits)``."""
        joints = []
        prev = np.zeros(6)
        for row in table:
            joints.append(ChainJoint(row["name"], REVOLUTE, origin=prev, offset=row.get("offset", 0.0),
                                     zero_prior=row.get("zero_prior"), limits=row.get("limits", (-math.pi, math.pi))))
            prev = np.array([row.get("a", 0.0), 0.0, row.get("d", 0.0), row.get("alpha", 0.0), 0.0, 0.0])
        tool_pose = vect(mat(prev) @ mat(tool))
        return cls(name, joints, base=base, tool=tool_pose)

    @property
    def joint_names(self):
        """Names of the moving joints, in chain order."""
        return [j.name for j in self.joints]

    @property
    def n(self):
        """Number of moving joints."""
        return len(self.joints)

    def fk(self, q, delta=None, upto=None):
        """Tool pose in the base's parent frame, batched: q (..., n) -> (..., 4, 4).

        ``upto=k`` stops after the k-th moving joint (no tool).
        """
        q = np.asarray(q, dtype=float)
        theta = q + np.array([j.offset for j in self.joints])
        if delta is not None:
            theta = theta + delta
        T = np.broadcast_to(mat(self.base), q.shape[:-1] + (4, 4))
        k = 0
        for j in self.all_joints:
            if upto is not None and k >= upto:
                return T
            if j.kind == FIXED:
                T = T @ mat(j.origin)
            else:
                T = T @ j.transform(theta[..., k])
                k += 1
        return T if upto is not None else T @ mat(self.tool)

    def add_to_graph(self, graph, prefix, joint_values, base_frame=None, zero_vars=None, tool_frame=None):
        """Add the chain as links; returns the tool frame name.

        ``joint_values``: one Expr (number or variable name) per moving joint.
        ``zero_vars``: names of shared free variables of the joint zeros (see
        :meth:`declare_zeros`), or None for a nominal arm.  The chain starts at
        ``base_frame`` (already placed) or at a new frame ``<prefix>/base`` attached to the
        root with the base pose.
        """
        if len(joint_values) != self.n:
            raise ValueError(f"robot {self.name!r}: {self.n} joint values expected, got {len(joint_values)}")
        if base_frame is None:
            base_frame = f"{prefix}/base"
            graph.attach(graph.root, base_frame, Link(f"{prefix}/base", pose=dict(zip(PARAMS, self.base.tolist()))))
        parent, k = base_frame, 0
        for j in self.all_joints:
            frame = f"{prefix}/{j.name}"
            if j.kind == FIXED:
                pose = dict(zip(PARAMS, j.origin.tolist()))
            else:
                theta = Expr.of(joint_values[k]) + j.offset
                if zero_vars is not None:
                    theta = theta + Expr.of(zero_vars[k])
                pose = j.pose_exprs(theta)
                k += 1
            graph.attach(parent, frame, Link(frame, pose=pose))
            parent = frame
        tool = tool_frame or f"{prefix}/tool"
        graph.attach(parent, tool, Link(f"{prefix}/tool", pose=dict(zip(PARAMS, self.tool.tolist()))))
        return tool

    def declare_zeros(self, graph, prefix=""):
        """Declare one shared free variable per joint zero with its prior; returns the names."""
        names = []
        for j in self.joints:
            name = f"{prefix}{j.name}_zero"
            graph.add_free(name, j.zero_prior, unit="rad" if j.kind == REVOLUTE else "m")
            names.append(name)
        return names


RX90_DH = [  # d, a, alpha, offset: the paper's table (section 7: j2 offset -pi/2, j3 +pi/2)
    (0.42, 0.0, -math.pi / 2, 0.0),
    (0.0, 0.45, 0.0, -math.pi / 2),
    (0.0, 0.0, math.pi / 2, math.pi / 2),
    (0.45, 0.0, -math.pi / 2, 0.0),
    (0.0, 0.0, math.pi / 2, 0.0),
    (0.085, 0.0, 0.0, 0.0),
]


def rx90(name="rx90", base=(0, 0, 0, 0, 0, 0), tool=(0, 0, 0, 0, 0, 0), zero_sigma=0.01,
         joint_prefix="j", limit=math.radians(170.0)):
    """Staubli RX90 with the DH table used in the paper's examples (metres, radians)."""
    table = [dict(name=f"{joint_prefix}{i + 1}", d=d, a=a, alpha=al, offset=off,
                  zero_prior=Gaussian(0.0, zero_sigma), limits=(-limit, limit))
             for i, (d, a, al, off) in enumerate(RX90_DH)]
    return SerialChain.from_dh(name, table, base=base, tool=tool)
