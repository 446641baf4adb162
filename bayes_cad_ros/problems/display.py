"""World-frame geometry of a scene at a solution, and its Monte Carlo "ghosts" (paper 5.2.2).

Pure numpy: the RViz markers (:mod:`bayes_cad_ros.ros.markers`) and the matplotlib
pictures (:mod:`bayes_cad_ros.render`) both draw these primitives, so the two views agree.

* ``polygon``: a face, its vertices in the world frame (n, 3);
* ``sphere``, ``cylinder``: centre/pose and dimensions;
* ``points``: probe contact points;
* ``chain``: a robot's joint origins from base to tool (a polyline).

Ghosts are the same entities drawn at poses sampled from the uncertainty: for a
calibration, the posterior samples of the unknowns; for an IK solution, the arms'
joint-zero errors drawn from their priors (the spread of the held parts).
"""

import numpy as np

from ..core.geometry import Cylinder, Face, Sphere
from ..core.model import Model


def _entity_frames(scene, graph):
    return [n for n, e in scene.entities.items() if isinstance(e, (Face, Sphere, Cylinder)) and n in graph.frames]


class SceneGeometry:
    """Evaluates entity poses of one graph for unknowns X and free values L."""

    def __init__(self, scene, graph):
        self.scene = scene
        self.graph = graph
        self.frames = _entity_frames(scene, graph)
        self.robots = [r for r in scene.robots.values() if r.mode == "unknown"]
        self.model = Model(graph, extra_frames=self.frames) if self.frames else None

    def poses(self, X, L):
        """Return the entity frames' poses, shape (E, P', N', 4, 4), for X (P, dx) and L (Pl, N, dl)."""
        return self.model.frame_poses(self.frames, np.atleast_2d(X), L)

    def nominal_L(self):
        """Free variables at their means, shaped (1, 1, dl)."""
        return self.model.l_moments()[0][None, None, :] if self.model.dl else np.zeros((1, 1, 0))

    def primitives(self, x, L=None, contacts=()):
        """Primitives at unknowns x (dx,) and free values L (1, 1, dl) (default: nominal)."""
        out = []
        if self.model is not None:
            L = self.nominal_L() if L is None else L
            T = self.poses(np.asarray(x)[None], L).reshape(len(self.frames), 4, 4)
            X = {n: i for i, n in enumerate(self.model.x_names)}
            values = {n: float(x[i]) for n, i in X.items()}
            for name, Ti in zip(self.frames, T):
                out.append(_primitive(name, self.scene.entities[name], Ti, values))
        if contacts:
            out.append({"kind": "points", "name": "contacts", "points": contact_points(self.scene, contacts)})
        for r in self.robots:
            q = np.array([x[self.model.x_index[j]] for j in r.chain.joint_names]) if self.model else None
            if q is not None:
                pts = [r.chain.fk(q, upto=k)[:3, 3] for k in range(1, r.chain.n + 1)] + [r.chain.fk(q)[:3, 3]]
                base = r.chain.fk(q, upto=0)[:3, 3]
                out.append({"kind": "chain", "name": r.name, "points": np.array([base] + pts)})
        return out

    def ghosts(self, x, samples=None, rng=None, n=30, kind="posterior"):
        """Return the primitives of ``n`` uncertainty samples.

        ``kind='posterior'``: unknowns from ``samples`` (k, dx), free values nominal.
        ``kind='free'``: unknowns at ``x``, free variables drawn from their priors.
        """
        out = []
        if self.model is None:
            return out
        if kind == "posterior" and samples is not None and len(samples):
            for s in np.asarray(samples)[:n]:
                out.append(self.primitives(s))
        else:
            rng = rng or np.random.default_rng(0)
            Ls = self.model.sample_l(rng, n)
            for l in Ls:
                out.append(self.primitives(x, l[None, None, :]))
        return out


def _primitive(name, ent, T, values):
    if isinstance(ent, Face):
        local = np.array([[vx.evaluate(values), vy.evaluate(values), 0.0] for vx, vy in ent.vertices])
        return {"kind": "polygon", "name": name, "points": local @ T[:3, :3].T + T[:3, 3], "normal": T[:3, 2]}
    if isinstance(ent, Sphere):
        return {"kind": "sphere", "name": name, "center": T[:3, 3], "radius": ent.radius.evaluate(values)}
    return {"kind": "cylinder", "name": name, "pose": T, "radius": ent.radius.evaluate(values),
            "length": ent.length.evaluate(values)}


def contact_points(scene, contacts):
    """Nominal probe tip positions (n, 3) of contacts in the root frame."""
    m = scene.measurement
    if m is None:
        return np.zeros((0, 3))
    r = scene.robots[m.robot]
    return np.array([r.chain.fk(c.reading(r.chain.joint_names))[:3, 3] for c in contacts]).reshape(-1, 3)


def bounds(prims):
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
