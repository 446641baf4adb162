"""Serial arms as links of the kinematic graph, with uncertain joint zeros.

A standard DH joint is ``A_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)`` with
``theta_i = q_i + offset_i + delta_i`` (``q`` the joint reading or unknown, ``delta`` the
uncertain joint zero).  The product ``A_1 ... A_n`` is regrouped as
``[Rz(theta_1)] [D_1 Rz(theta_2)] ... [D_{n-1} Rz(theta_n)] [D_n tool]``, and each
bracket ``Tz(d) Tx(a) Rx(alpha) Rz(theta)`` is exactly the pose 6-vector
``(a, 0, d, alpha, 0, theta)`` of :mod:`.poses`: one graph link and one frame per joint.

Revolute joints only in DH tables; :mod:`bayes_cad_ros.scene.urdf` builds chains from
URDF (revolute, prismatic, fixed) with the same graph interface.
"""

import math

import numpy as np

from .distributions import Gaussian
from .expressions import Expr
from .graph import Link
from .poses import mat, vect


class DHJoint:
    """One revolute joint of a standard DH table."""

    def __init__(self, name, d=0.0, a=0.0, alpha=0.0, offset=0.0, zero_sigma=0.01, limits=(-math.pi, math.pi)):
        self.name = name
        self.d, self.a, self.alpha, self.offset = float(d), float(a), float(alpha), float(offset)
        self.zero_sigma = float(zero_sigma)
        lo, hi = limits
        if not lo < hi:
            raise ValueError(f"joint {name!r}: limits need low < high, got {limits}")
        self.limits = (float(lo), float(hi))


class DHRobot:
    """A serial arm: base pose, DH joints, tool pose after the last joint."""

    def __init__(self, name, joints, base=(0, 0, 0, 0, 0, 0), tool=(0, 0, 0, 0, 0, 0)):
        self.name = name
        self.joints = list(joints)
        self.base = np.asarray(base, dtype=float)
        self.tool = np.asarray(tool, dtype=float)

    @property
    def joint_names(self):
        """Joint names in chain order."""
        return [j.name for j in self.joints]

    @property
    def n(self):
        """Number of joints."""
        return len(self.joints)

    def _fixed(self, i):
        """Pose (a, 0, d, alpha, 0, 0) of D_i."""
        j = self.joints[i]
        return np.array([j.a, 0.0, j.d, j.alpha, 0.0, 0.0])

    def last_link_pose(self):
        """Pose of ``D_n @ tool`` as a 6-vector."""
        return vect(mat(self._fixed(self.n - 1)) @ mat(self.tool))

    def fk(self, q, delta=None, upto=None):
        """Tool pose in the world, batched: q (..., n) -> (..., 4, 4).

        ``upto=k`` returns the frame after joint k's rotation and D_k (the standard DH
        frame k), without the tool.
        """
        q = np.asarray(q, dtype=float)
        theta = q + np.array([j.offset for j in self.joints])
        if delta is not None:
            theta = theta + delta
        T = np.broadcast_to(mat(self.base), q.shape[:-1] + (4, 4))
        n = self.n if upto is None else upto
        for i in range(n):
            v = np.zeros(q.shape[:-1] + (6,))
            v[..., 5] = theta[..., i]
            T = T @ mat(v) @ mat(self._fixed(i))
        if upto is None:
            T = T @ mat(self.tool)
        return T

    def add_to_graph(self, graph, prefix, joint_values, base_frame=None, zero_vars=None,
                     tool_frame=None):
        """Add the chain as links; returns the tool frame name.

        ``joint_values``: one Expr (or number or variable name) per joint, the reading
        ``q_i``.  ``zero_vars``: names of the shared free variables of the joint zeros
        (declared by :meth:`declare_zeros`), or None for a nominal arm.  The base frame
        ``base_frame`` must already be placed; by default the chain starts at a new frame
        ``<prefix>/base`` attached to the root with the robot's base pose.
        """
        if len(joint_values) != self.n:
            raise ValueError(f"robot {self.name!r}: {self.n} joint values expected, got {len(joint_values)}")
        if base_frame is None:
            base_frame = f"{prefix}/base"
            graph.attach(graph.root, base_frame, Link(f"{prefix}/base", pose=dict(zip(
                ("tx", "ty", "tz", "rx", "ry", "rz"), self.base.tolist()))))
        parent = base_frame
        for i, j in enumerate(self.joints):
            theta = Expr.of(joint_values[i]) + j.offset
            if zero_vars is not None:
                theta = theta + Expr.of(zero_vars[i])
            pose = {"rz": theta}
            if i > 0:
                fx = self._fixed(i - 1)
                pose.update(tx=fx[0], tz=fx[2], rx=fx[3])
            frame = f"{prefix}/{j.name}"
            graph.attach(parent, frame, Link(f"{prefix}/{j.name}", pose=pose))
            parent = frame
        tool = tool_frame or f"{prefix}/tool"
        graph.attach(parent, tool, Link(f"{prefix}/tool", pose=dict(zip(
            ("tx", "ty", "tz", "rx", "ry", "rz"), self.last_link_pose().tolist()))))
        return tool

    def declare_zeros(self, graph, prefix=""):
        """Declare one shared free variable per joint zero, ``delta ~ N(0, zero_sigma)``."""
        names = []
        for j in self.joints:
            name = f"{prefix}{j.name}_zero"
            graph.add_free(name, Gaussian(0.0, j.zero_sigma), unit="rad")
            names.append(name)
        return names


def rx90(name="rx90", base=(0, 0, 0, 0, 0, 0), tool=(0, 0, 0, 0, 0, 0), zero_sigma=0.01,
         joint_prefix="j", limit=math.radians(170.0)):
    """Staubli RX90 with the DH table used in the paper's examples (metres, radians)."""
    half = math.pi / 2
    table = [  # d, a, alpha, offset
        (0.42, 0.0, -half, 0.0),
        (0.0, 0.45, 0.0, -half),
        (0.0, 0.0, half, half),
        (0.45, 0.0, -half, 0.0),
        (0.0, 0.0, half, 0.0),
        (0.085, 0.0, 0.0, 0.0),
    ]
    joints = [DHJoint(f"{joint_prefix}{i + 1}", d=d, a=a, alpha=al, offset=off, zero_sigma=zero_sigma,
                      limits=(-limit, limit)) for i, (d, a, al, off) in enumerate(table)]
    return DHRobot(name, joints, base=base, tool=tool)
