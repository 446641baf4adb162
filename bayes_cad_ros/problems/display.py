"""World-frame geometry of a scene at a solution, and its Monte Carlo "ghosts" (paper 5.2.2).

Pure numpy: the RViz markers (:mod:`bayes_cad_ros.ros.markers`) and the matplotlib
pictures (:mod:`bayes_cad_ros.render`) both draw these primitives, so the two views agree.

* ``polygon``: a face, its vertices in the world frame (n, 3);
* ``sphere``, ``cylinder``: centre/pose and dimensions;
* ``points``: probe contact points;
* ``chain``: a robot's joint origins from base to tool (a polyline).

Ghosts are the same entities drawn at poses sampled from the uncertainty: for a
calibration, the posterior samples of the unknowns; for an IK solution, the arms'
joint-zero errors drawn from their priors (the spread of the held parts and of the arms
themselves: the unknown-joint arms are drawn from the graph's frames, so a scene with no
entity at all, a pose goal, still has its arms and their spread to draw).
"""

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from ..core.geometry import Cylinder, Entity, Face, Sphere
from ..core.graph import KinematicGraph
from ..core.model import Model
from ..core.robots import SerialChain
from .contacts import Contact
from .ik import Arm

Primitive = dict[str, Any]


class SceneGeometry:
    """Evaluates entity poses of one graph for unknowns X and free values L.

    Parameters
    ----------
    graph : KinematicGraph
        The problem solved.
    entities : mapping of str to Entity
        The scene's entities; faces, spheres and cylinders in the graph are drawn.
    arms : sequence of Arm
        Robots whose joint angles are unknowns (drawn as chains at the solution).
    probe : SerialChain, optional
        The measuring arm: contact points are its tool tip at each contact's readings.
    """

    def __init__(self, graph: KinematicGraph, entities: Mapping[str, Entity], arms: Sequence[Arm] = (),
                 probe: SerialChain | None = None) -> None:
        self.graph = graph
        self.entities = dict(entities)
        self.frames = [n for n, e in self.entities.items() if isinstance(e, (Face, Sphere, Cylinder)) and n in graph.frames]
        self.arms = list(arms)
        self.probe = probe
        self.arm_frames = {a.name: fr for a in self.arms if (fr := _arm_frames(graph, a)) is not None}
        extra = self.frames + [f for fr in self.arm_frames.values() for f in fr]
        self.model = Model(graph, extra_frames=extra) if extra else None

    def poses(self, X: np.ndarray, L: np.ndarray) -> np.ndarray:
        """Return the entity frames' poses.

        Parameters
        ----------
        X : ndarray, shape (P, dx)
            Unknowns, one row per drawn state.
        L : ndarray, shape (Pl, N, dl)
            Free variables (broadcast against X).

        Returns
        -------
        ndarray, shape (E, P', N', 4, 4)
            One pose per drawn entity (``frames``), broadcast over P and N.
        """
        assert self.model is not None
        return self.model.frame_poses(self.frames, np.atleast_2d(X), L)

    def nominal_L(self) -> np.ndarray:
        """Free variables at their means, shaped (1, 1, dl)."""
        assert self.model is not None
        return self.model.l_moments()[0][None, None, :] if self.model.dl else np.zeros((1, 1, 0))

    def primitives(self, x: np.ndarray, L: np.ndarray | None = None, contacts: Sequence[Contact] = ()) -> list[Primitive]:
        """Return the primitives drawn at a solution.

        Parameters
        ----------
        x : ndarray, shape (dx,)
            Unknowns.
        L : ndarray, shape (1, 1, dl), optional
            Free variables (default: their means).
        contacts : sequence of Contact
            Drawn as the probe's tip points (with a ``probe``).

        Returns
        -------
        list of dict
            ``polygon`` (points (n, 3), normal), ``sphere`` (center, radius), ``cylinder``
            (pose, radius, length), ``points`` (n, 3) and ``chain`` (joint origins) primitives.
        """
        out = []
        values: dict[str, float] = {}
        if self.model is not None:
            L = self.nominal_L() if L is None else L
            values = {n: float(x[i]) for i, n in enumerate(self.model.x_names)}
            values.update({n: float(v) for n, v in zip(self.model.l_names, np.asarray(L).reshape(-1)[:self.model.dl])})
            if self.frames:
                T = self.poses(np.asarray(x)[None], L).reshape(len(self.frames), 4, 4)
                for name, Ti in zip(self.frames, T):
                    out.append(_primitive(name, self.entities[name], Ti, values))
        if contacts and self.probe is not None:
            # a self-calibrated probe's kinematics are expressions of the unknowns: the tips at x
            out.append({"kind": "points", "name": "contacts", "points": contact_points(self.probe, contacts, values)})
        if self.model is not None:
            for r in self.arms:
                if r.name in self.arm_frames:          # from the graph: with the free values L (joint zeros)
                    F = self.model.frame_poses(self.arm_frames[r.name], np.asarray(x)[None],
                                               self.nominal_L() if L is None else L)
                    pts = np.asarray(F).reshape(len(self.arm_frames[r.name]), 4, 4)[:, :3, 3]
                    out.append({"kind": "chain", "name": r.name, "points": pts})
                else:
                    out.append(_chain(r, np.array([x[self.model.x_index[j]] for j in r.chain.joint_names])))
        return out

    def ghosts(self, x: np.ndarray, samples: np.ndarray | None = None, rng: np.random.Generator | None = None,
               n: int = 30, kind: str = "posterior") -> list[list[Primitive]]:
        """Return the primitives of ``n`` uncertainty samples.

        Parameters
        ----------
        x : ndarray, shape (dx,)
            The solution.
        samples : ndarray, shape (k, dx), optional
            Posterior samples of the unknowns.
        rng : numpy.random.Generator, optional
            For ``kind='free'`` (default seed 0).
        n : int
            Ghosts wanted.
        kind : str
            ``'posterior'``: unknowns from ``samples``, free values nominal;
            ``'free'``: unknowns at ``x``, free variables drawn from their priors.

        Returns
        -------
        list of list of dict
            One primitive list per ghost.
        """
        if self.model is None:
            return []
        if kind == "posterior" and samples is not None and len(samples):
            return [self.primitives(s) for s in np.asarray(samples)[:n]]
        Ls = self.model.sample_l(rng or np.random.default_rng(0), n)
        return [self.primitives(x, l[None, None, :]) for l in Ls]


def _arm_frames(graph: KinematicGraph, arm: Arm) -> list[str] | None:
    """Return the graph frames of an unknown-joint arm, base to tool (None when the graph does not hold them)."""
    tool = graph.links.get(f"{arm.name}/tool")
    frames = [f"{arm.name}/base"] + [f"{arm.name}/{j.name}" for j in arm.chain.all_joints]
    if tool is None or tool.child is None or not all(f in graph.frames for f in frames):
        return None
    return frames + [tool.child]


def _chain(arm: Arm, q: np.ndarray) -> Primitive:
    c = arm.chain
    pts = [c.fk(q, upto=k)[:3, 3] for k in range(1, c.n + 1)] + [c.fk(q)[:3, 3]]
    return {"kind": "chain", "name": arm.name, "points": np.array([c.fk(q, upto=0)[:3, 3]] + pts)}


def _primitive(name: str, ent: Entity, T: np.ndarray, values: dict[str, float]) -> Primitive:
    if isinstance(ent, Face):
        local = np.array([[vx.evaluate(values), vy.evaluate(values), 0.0] for vx, vy in ent.vertices])
        return {"kind": "polygon", "name": name, "points": local @ T[:3, :3].T + T[:3, 3], "normal": T[:3, 2]}
    if isinstance(ent, Sphere):
        return {"kind": "sphere", "name": name, "center": T[:3, 3], "radius": ent.radius.evaluate(values)}
    assert isinstance(ent, Cylinder)
    return {"kind": "cylinder", "name": name, "pose": T, "radius": ent.radius.evaluate(values),
            "length": ent.length.evaluate(values)}


def contact_points(probe: SerialChain, contacts: Iterable[Contact], values: Mapping[str, float] | None = None
                   ) -> np.ndarray:
    """Return the nominal probe tip positions of contacts in the root frame.

    Parameters
    ----------
    probe : SerialChain
        The measuring arm (base and tool included).
    contacts : iterable of Contact
    values : mapping of str to float, optional
        Values of the variables the probe's kinematics depend on (self-calibration).

    Returns
    -------
    ndarray, shape (n, 3)
    """
    return np.array([probe.fk(c.reading(probe.joint_names), values=values)[:3, 3] for c in contacts]).reshape(-1, 3)


def bounds(prims: Iterable[Primitive]) -> np.ndarray:
    """Return the axis-aligned bounds of a primitive list, shape (2, 3)."""
    pts = []
    for p in prims:
        if p["kind"] in ("polygon", "points", "chain"):
            pts.append(np.asarray(p["points"]).reshape(-1, 3))
        elif p["kind"] == "sphere":
            pts.append(np.asarray(p["center"])[None] + [[-p["radius"]] * 3, [p["radius"]] * 3])
        else:
            pts.append(np.asarray(p["pose"])[None, :3, 3])
    P = np.concatenate(pts) if pts else np.zeros((1, 3))
    return np.stack([P.min(axis=0), P.max(axis=0)])
