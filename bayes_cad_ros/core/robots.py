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

Self-calibration makes the kinematic parameters themselves unknowns: every origin
parameter, joint offset and tool parameter may be an affine :class:`~.expressions.Expr`
of problem variables (``a: "a2"``, ``offset: -pi/2 + zero_j2``, ``tool tz: tool_tz``).
The graph takes such expressions as they are (each link parameter is affine); the
numeric forward kinematics then needs the variables' values (``fk(..., values=...)`` or
:meth:`SerialChain.bind`).  Chains without expressions keep the purely numeric paths.
"""

import math
import numbers
from typing import Any, Mapping, Optional, Sequence, cast

import numpy as np

from .distributions import Distribution, Gaussian
from .expressions import Expr, ExprLike
from .graph import KinematicGraph, Link
from .poses import PARAMS, mat, rotation_matrix, vect

REVOLUTE, PRISMATIC, FIXED = "revolute", "prismatic", "fixed"


def pose_exprs(pose: Any, what: str = "pose") -> tuple[Expr, ...]:
    """Six Exprs ``(tx ty tz rx ry rz)`` from a 6-sequence or a mapping of PARAMS (missing = 0).

    Parameters
    ----------
    pose : (6,) sequence or array, or mapping of PARAMS
        Entries may be numbers, variable names or :class:`Expr`.
    what : str
        Names the pose in error messages.

    Returns
    -------
    tuple of 6 Expr
    """
    if isinstance(pose, dict):
        bad = set(pose) - set(PARAMS)
        if bad:
            raise ValueError(f"{what}: unknown pose parameters {sorted(bad)}; expected {PARAMS}")
        seq = [pose.get(p, 0.0) for p in PARAMS]
    else:
        seq = list(np.asarray(pose, dtype=object).reshape(-1)) if not isinstance(pose, (list, tuple)) else list(pose)
    if len(seq) != 6:
        raise ValueError(f"{what}: a pose has 6 entries (tx ty tz rx ry rz), got {len(seq)}")
    try:
        return tuple(Expr.of(float(v)) if isinstance(v, numbers.Real) else Expr.of(v) for v in seq)
    except TypeError as exc:
        raise ValueError(f"{what}: {exc}") from None


def _const(exprs: Sequence[Expr]) -> Optional[np.ndarray]:
    """Numeric array of constant Exprs, or None when any depends on a variable."""
    if all(e.is_const for e in exprs):
        return np.array([e.const for e in exprs], dtype=float)
    return None


def _variables(exprs: Sequence[Expr]) -> set[str]:
    return set().union(*(e.variables() for e in exprs))


def _evaluate(exprs: Sequence[Expr], values: Optional[Mapping[str, Any]], what: str) -> np.ndarray:
    """Evaluate Exprs with ``values`` (scalars or broadcastable arrays): (..., len(exprs))."""
    missing = sorted(_variables(exprs) - set(values or {}))
    if missing:
        raise ValueError(f"{what} depends on {missing}: pass their values")
    # values is None only when no expression has a variable, and then evaluate reads none
    cols = [np.asarray(e.evaluate(cast("Mapping[str, Any]", values)), dtype=float) for e in exprs]
    return np.stack(np.broadcast_arrays(*cols), axis=-1)


class ChainJoint:
    """One joint: origin pose, motion kind, offset, joint-zero prior, limits.

    ``origin`` (6 entries) and ``offset`` may hold affine expressions of unknowns.
    """

    def __init__(self, name: str, kind: str = REVOLUTE, origin: Any = (0, 0, 0, 0, 0, 0), offset: ExprLike = 0.0,
                 zero_prior: Optional[Distribution] = None,
                 limits: tuple[float, float] = (-math.pi, math.pi)) -> None:
        if kind not in (REVOLUTE, PRISMATIC, FIXED):
            raise ValueError(f"joint {name!r}: kind must be revolute, prismatic or fixed, got {kind!r}")
        self.name = name
        self.kind = kind
        self.origin_exprs = pose_exprs(origin, f"joint {name!r} origin")
        try:
            self.offset_expr = Expr.of(float(offset) if isinstance(offset, numbers.Real) else offset)
        except TypeError as exc:
            raise ValueError(f"joint {name!r} offset: {exc}") from None
        if kind == PRISMATIC and _const(self.origin_exprs[3:]) is None:
            raise ValueError(f"joint {name!r}: a prismatic joint's origin rotation must be numeric")
        self._origin = _const(self.origin_exprs)
        self.zero_prior = zero_prior if zero_prior is not None else Gaussian(0.0, 0.01 if kind == REVOLUTE else 1e-4)
        lo, hi = limits
        if not lo < hi:
            raise ValueError(f"joint {name!r}: limits need low < high, got {limits}")
        self.limits = (float(lo), float(hi))

    @property
    def symbolic(self) -> bool:
        """True when the origin or the offset depends on variables."""
        return self._origin is None or not self.offset_expr.is_const

    def variables(self) -> set[str]:
        """Names of the variables the origin and offset depend on."""
        return _variables(self.origin_exprs) | self.offset_expr.variables()

    @property
    def origin(self) -> np.ndarray:
        """Numeric origin pose (6,); ValueError when it depends on variables (see :meth:`origin_at`)."""
        if self._origin is None:
            raise ValueError(f"joint {self.name!r}: the origin depends on {sorted(_variables(self.origin_exprs))}; "
                             "use origin_at(values)")
        return self._origin

    @property
    def offset(self) -> float:
        """Numeric joint offset; ValueError when it depends on variables (see :meth:`offset_at`)."""
        if not self.offset_expr.is_const:
            raise ValueError(f"joint {self.name!r}: the offset depends on {sorted(self.offset_expr.variables())}; "
                             "use offset_at(values)")
        return self.offset_expr.const

    def origin_at(self, values: Optional[Mapping[str, Any]] = None) -> np.ndarray:
        """Origin pose for variable values.

        Parameters
        ----------
        values : mapping of str to float or (...) array, optional
            Needed when the origin depends on variables.

        Returns
        -------
        (6,) or (..., 6) array
        """
        if self._origin is not None:
            return self._origin
        return _evaluate(self.origin_exprs, values, f"joint {self.name!r} origin")

    def offset_at(self, values: Optional[Mapping[str, Any]] = None) -> Any:
        """Return the joint offset for variable values (scalar or array)."""
        if self.offset_expr.is_const:
            return self.offset_expr.const
        return _evaluate([self.offset_expr], values, f"joint {self.name!r} offset")[..., 0]

    @property
    def zero_sigma(self) -> float:
        """Standard deviation of the joint-zero prior."""
        return float(math.sqrt(self.zero_prior.moments()[1]))

    def pose_exprs(self, theta: ExprLike) -> dict[str, Expr]:
        """Return the joint's link parameters for a joint value expression ``theta``."""
        o = self.origin_exprs
        pose = dict(zip(PARAMS, o))
        if self.kind == REVOLUTE:
            pose["rz"] = Expr.of(theta) + o[5]
        elif self.kind == PRISMATIC:
            axis = rotation_matrix(o[3].const, o[4].const, o[5].const)[:, 2]
            for k, p in enumerate(("tx", "ty", "tz")):
                pose[p] = Expr.of(theta) * float(axis[k]) + o[k]
        return pose

    def transform(self, theta: Any, values: Optional[Mapping[str, Any]] = None) -> np.ndarray:
        """Return the numeric link transforms for joint values.

        Parameters
        ----------
        theta : (...) array
            Joint values including the offset (rad or m).
        values : mapping, optional
            Variable values, as :meth:`origin_at`.

        Returns
        -------
        (..., 4, 4) array
            Broadcast over theta and the origin's leading axes.
        """
        theta = np.asarray(theta, dtype=float)
        origin = self.origin_at(values)
        shape = np.broadcast_shapes(theta.shape, np.shape(origin)[:-1])
        v = np.broadcast_to(origin, shape + (6,)).copy()
        if self.kind == REVOLUTE:
            v[..., 5] += theta
            return mat(v)
        T = mat(v)
        if self.kind == PRISMATIC:
            T[..., :3, 3] += theta[..., None] * T[..., :3, 2]
        return T


def fold_tool(flange: Sequence[Expr], tool: Sequence[Expr]) -> Optional[tuple[Expr, ...]]:
    """Return the pose Exprs of ``mat(flange) @ mat(tool)`` when affine, else None.

    The product is affine in the translations when both rotations are numeric
    (``t = t_f + R_f t_tool``); the rotation is then a constant.
    """
    if _const(flange) is not None and _const(tool) is not None:
        return pose_exprs(vect(mat(cast(np.ndarray, _const(flange))) @ mat(cast(np.ndarray, _const(tool)))))
    if _const(flange[3:]) is None or _const(tool[3:]) is None:
        return None
    Rf = rotation_matrix(*cast(np.ndarray, _const(flange[3:])))      # numeric: checked above
    # entries of |R| <= 1e-15 are rounding noise of pi/2 angles: no coefficient for them
    t = [flange[i] + sum((tool[k] * float(Rf[i, k]) for k in range(3) if abs(Rf[i, k]) > 1e-15), Expr(0.0))
         for i in range(3)]
    R = mat(np.r_[0.0, 0.0, 0.0, _const(flange[3:])]) @ mat(np.r_[0.0, 0.0, 0.0, _const(tool[3:])])
    return tuple(t) + pose_exprs(vect(R))[3:]


class SerialChain:
    """A serial arm: base pose (in its parent frame), joints, tool pose after the last joint.

    ``base`` is numeric; ``tool`` (and the joints' origins and offsets) may hold affine
    expressions of unknowns (see the module docstring).
    """

    def __init__(self, name: str, joints: Sequence[ChainJoint], base: Any = (0, 0, 0, 0, 0, 0),
                 tool: Any = (0, 0, 0, 0, 0, 0)) -> None:
        self.name = name
        self.all_joints = list(joints)
        self.joints = [j for j in self.all_joints if j.kind != FIXED]
        self.base = np.asarray(base, dtype=float)
        self.tool_exprs = pose_exprs(tool, f"robot {name!r} tool")
        self._tool = _const(self.tool_exprs)
        # (D_n, tool) when from_dh folded the last DH step into the tool: lets a URDF
        # export keep a flange link between the last joint and the tool
        self.flange_split: Optional[tuple[tuple[Expr, ...], tuple[Expr, ...]]] = None
        names = [j.name for j in self.all_joints]
        if len(set(names)) != len(names):
            raise ValueError(f"robot {name!r}: joint names must be unique")

    @classmethod
    def from_dh(cls, name: str, table: Sequence[Mapping[str, Any]], base: Any = (0, 0, 0, 0, 0, 0),
                tool: Any = (0, 0, 0, 0, 0, 0)) -> "SerialChain":
        """From standard DH rows ``dict(name, d, a, alpha, offset, zero_prior, limits)``.

        ``d, a, alpha, offset`` and the tool's entries may be affine expressions of
        unknowns.  The last ``D_n`` is folded into the tool when the product stays affine
        (numeric ``alpha_n`` and tool rotation), else it becomes a fixed joint
        ``<last joint>_flange``.
        """
        joints = []
        prev = pose_exprs((0,) * 6)
        for row in table:
            joints.append(ChainJoint(row["name"], REVOLUTE, origin=prev, offset=row.get("offset", 0.0),
                                     zero_prior=row.get("zero_prior"), limits=row.get("limits", (-math.pi, math.pi))))
            prev = pose_exprs([row.get("a", 0.0), 0.0, row.get("d", 0.0), row.get("alpha", 0.0), 0.0, 0.0],
                              f"robot {name!r} joint {row['name']!r}")
        tool_e = pose_exprs(tool, f"robot {name!r} tool")
        folded = fold_tool(prev, tool_e)
        split: Optional[tuple[tuple[Expr, ...], tuple[Expr, ...]]] = (prev, tool_e)
        if folded is None:
            joints.append(ChainJoint(f"{joints[-1].name}_flange", FIXED, origin=prev))
            folded, split = tool_e, None
        chain = cls(name, joints, base=base, tool=folded)
        chain.flange_split = split
        return chain

    @property
    def joint_names(self) -> list[str]:
        """Names of the moving joints, in chain order."""
        return [j.name for j in self.joints]

    @property
    def n(self) -> int:
        """Number of moving joints."""
        return len(self.joints)

    @property
    def tool(self) -> np.ndarray:
        """Numeric tool pose (6,); ValueError when it depends on variables."""
        if self._tool is None:
            raise ValueError(f"robot {self.name!r}: the tool depends on {sorted(_variables(self.tool_exprs))}; "
                             "use bind(values) or fk(..., values=...)")
        return self._tool

    @property
    def symbolic(self) -> bool:
        """True when any origin, offset or the tool depends on variables."""
        return self._tool is None or any(j.symbolic for j in self.all_joints)

    def variables(self) -> set[str]:
        """Names of the variables the kinematic parameters depend on."""
        return _variables(self.tool_exprs).union(*(j.variables() for j in self.all_joints))

    def bind(self, values: Mapping[str, Any]) -> "SerialChain":
        """Numeric copy of the chain with every expression evaluated at ``values`` (scalars)."""
        joints = [ChainJoint(j.name, j.kind, origin=np.asarray(j.origin_at(values), dtype=float),
                             offset=float(j.offset_at(values)), zero_prior=j.zero_prior, limits=j.limits)
                  for j in self.all_joints]
        tool = self._tool if self._tool is not None else _evaluate(self.tool_exprs, values, f"robot {self.name!r} tool")
        return SerialChain(self.name, joints, base=self.base, tool=np.asarray(tool, dtype=float))

    def fk(self, q: Any, delta: Any = None, upto: Optional[int] = None,
           values: Optional[Mapping[str, Any]] = None) -> np.ndarray:
        """Tool pose in the base's parent frame, batched.

        Parameters
        ----------
        q : (..., n) array
            Joint readings of the moving joints.
        delta : (..., n) array, optional
            Joint-zero errors added to q.
        upto : int, optional
            Stop after the k-th moving joint (no tool).
        values : mapping, optional
            Variable values (scalars or arrays broadcasting against ``q[..., 0]``) for a
            chain whose parameters are expressions, e.g. posterior samples of the unknowns.

        Returns
        -------
        (..., 4, 4) array
        """
        q = np.asarray(q, dtype=float)
        if not self.symbolic:
            theta = q + np.array([j.offset for j in self.joints])
            lead = q.shape[:-1]
        else:
            missing = sorted(self.variables() - set(values or {}))
            if missing:
                raise ValueError(f"robot {self.name!r} depends on {missing}: pass their values")
            offs = [np.asarray(j.offset_at(values), dtype=float) for j in self.joints]
            lead = np.broadcast_shapes(q.shape[:-1], *(o.shape for o in offs),
                                       *(np.shape(j.origin_at(values))[:-1] for j in self.all_joints))
            theta = q + np.stack(np.broadcast_arrays(*(np.broadcast_to(o, lead) for o in offs)), axis=-1)
        if delta is not None:
            theta = theta + delta
        lead = np.broadcast_shapes(lead, theta.shape[:-1])
        T = np.broadcast_to(mat(self.base), lead + (4, 4))
        k = 0
        for j in self.all_joints:
            if upto is not None and k >= upto:
                return T
            if j.kind == FIXED:
                T = T @ mat(j.origin_at(values))
            else:
                T = T @ j.transform(theta[..., k], values)
                k += 1
        if upto is not None:
            return T
        tool = self._tool if self._tool is not None else _evaluate(self.tool_exprs, values, f"robot {self.name!r} tool")
        return T @ mat(tool)

    def add_to_graph(self, graph: KinematicGraph, prefix: str, joint_values: Sequence[ExprLike],
                     base_frame: Optional[str] = None, zero_vars: Optional[Sequence[str]] = None,
                     tool_frame: Optional[str] = None) -> str:
        """Add the chain as links; returns the tool frame name.

        ``joint_values``: one Expr (number or variable name) per moving joint.
        ``zero_vars``: names of shared free variables of the joint zeros (see
        :meth:`declare_zeros`), or None for a nominal arm.  The chain starts at
        ``base_frame`` (already placed) or at a new frame ``<prefix>/base`` attached to the
        root with the base pose.  Expression-valued origins, offsets and tool enter the
        links as they are (the links' parameters stay affine).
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
                pose = dict(zip(PARAMS, j.origin_exprs))
            else:
                theta = Expr.of(joint_values[k]) + j.offset_expr
                if zero_vars is not None:
                    theta = theta + Expr.of(zero_vars[k])
                pose = j.pose_exprs(theta)
                k += 1
            graph.attach(parent, frame, Link(frame, pose=pose))
            parent = frame
        tool = tool_frame or f"{prefix}/tool"
        graph.attach(parent, tool, Link(f"{prefix}/tool", pose=dict(zip(PARAMS, self.tool_exprs))))
        return tool

    def declare_zeros(self, graph: KinematicGraph, prefix: str = "") -> list[str]:
        """Declare one shared free variable per joint zero with its prior; returns the names."""
        names: list[str] = []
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


def rx90(name: str = "rx90", base: Any = (0, 0, 0, 0, 0, 0), tool: Any = (0, 0, 0, 0, 0, 0), zero_sigma: float = 0.01,
         joint_prefix: str = "j", limit: float = math.radians(170.0)) -> SerialChain:
    """Staubli RX90 with the DH table used in the paper's examples (metres, radians)."""
    table = [dict(name=f"{joint_prefix}{i + 1}", d=d, a=a, alpha=al, offset=off,
                  zero_prior=Gaussian(0.0, zero_sigma), limits=(-limit, limit))
             for i, (d, a, al, off) in enumerate(RX90_DH)]
    return SerialChain.from_dh(name, table, base=base, tool=tool)
