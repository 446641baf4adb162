"""RViz / Foxglove markers of a solution: workcell geometry, contacts, arms, and ghosts.

Namespaces and ids are stable between updates (``geometry``, ``contacts``, ``robot``,
``ghosts``; ids by entity index), so displays replace markers instead of flickering.
Ghosts are translucent copies of the uncertain entities at sampled poses (paper 5.2.2);
in ``cycle`` mode one ghost set is published at a time at a set rate, the paper's display.
"""

import numpy as np
from geometry_msgs.msg import Point, Pose, Quaternion, Vector3
from scipy.spatial.transform import Rotation
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from ..api import ghost_kind, scene_geometry

SOLID = (0.25, 0.55, 0.85, 0.9)
GHOST = (0.95, 0.45, 0.1, 0.15)
CONTACT = (0.9, 0.1, 0.1, 1.0)
ROBOT = (0.3, 0.3, 0.3, 1.0)


def _color(c):
    return ColorRGBA(r=float(c[0]), g=float(c[1]), b=float(c[2]), a=float(c[3]))


def _base(ns, mid, mtype, frame_id, stamp):
    m = Marker()
    m.header.frame_id = frame_id
    m.header.stamp = stamp
    m.ns = ns
    m.id = int(mid)
    m.type = mtype
    m.action = Marker.ADD
    m.pose.orientation.w = 1.0
    m.scale = Vector3(x=1.0, y=1.0, z=1.0)
    m.frame_locked = False
    return m


def primitive_markers(prims, ns, color, frame_id, stamp, id0=0):
    """Markers for a primitive list (see problems.display)."""
    out = []
    for k, p in enumerate(prims):
        mid = id0 + k
        if p["kind"] == "polygon":
            m = _base(ns, mid, Marker.TRIANGLE_LIST, frame_id, stamp)
            P = np.asarray(p["points"])
            for i in range(1, len(P) - 1):                       # fan triangulation (convex)
                for v in (P[0], P[i], P[i + 1]):
                    m.points.append(Point(x=float(v[0]), y=float(v[1]), z=float(v[2])))
            m.color = _color(color)
        elif p["kind"] == "sphere":
            m = _base(ns, mid, Marker.SPHERE, frame_id, stamp)
            c = p["center"]
            m.pose.position = Point(x=float(c[0]), y=float(c[1]), z=float(c[2]))
            d = 2.0 * float(p["radius"])
            m.scale = Vector3(x=d, y=d, z=d)
            m.color = _color(color)
        elif p["kind"] == "cylinder":
            m = _base(ns, mid, Marker.CYLINDER, frame_id, stamp)
            T = np.asarray(p["pose"])
            q = Rotation.from_matrix(T[:3, :3]).as_quat()
            m.pose = Pose(position=Point(x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
                          orientation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))
            d = 2.0 * float(p["radius"])
            m.scale = Vector3(x=d, y=d, z=float(p["length"]))
            m.color = _color(color)
        elif p["kind"] == "points":
            m = _base(ns, mid, Marker.SPHERE_LIST, frame_id, stamp)
            m.scale = Vector3(x=0.01, y=0.01, z=0.01)
            m.points = [Point(x=float(v[0]), y=float(v[1]), z=float(v[2])) for v in p["points"]]
            m.color = _color(CONTACT)
        else:                                                      # chain
            m = _base(ns, mid, Marker.LINE_STRIP, frame_id, stamp)
            m.scale = Vector3(x=0.02, y=0.0, z=0.0)
            m.points = [Point(x=float(v[0]), y=float(v[1]), z=float(v[2])) for v in p["points"]]
            m.color = _color(ROBOT)
        if ns == "geometry" and p["kind"] in ("points", "chain"):
            m.ns = "contacts" if p["kind"] == "points" else "robot"
        out.append(m)
    return out


class MarkerBuilder:
    """Builds the solution's MarkerArray and the ghost sets (kept for cycling)."""

    def __init__(self, scene, graph, x, samples, contacts=(), n_ghosts=30, seed=0):
        self.geo = scene_geometry(scene, graph)
        self.frame_id = scene.root
        self.solid = self.geo.primitives(np.asarray(x), contacts=contacts)
        self.ghost_sets = self.geo.ghosts(np.asarray(x), np.asarray(samples), np.random.default_rng(seed), n_ghosts,
                                          ghost_kind(scene))

    def all_markers(self, stamp):
        """Solid geometry and every ghost at once."""
        ms = primitive_markers(self.solid, "geometry", SOLID, self.frame_id, stamp)
        k = 0
        for g in self.ghost_sets:
            ms += primitive_markers(g, "ghosts", GHOST, self.frame_id, stamp, id0=k)
            k += len(g)
        return MarkerArray(markers=ms)

    def ghost_markers(self, i, stamp):
        """Return the i-th ghost set alone (cycle mode: same ids each time, so it replaces the last)."""
        if not self.ghost_sets:
            return None
        g = self.ghost_sets[i % len(self.ghost_sets)]
        return MarkerArray(markers=primitive_markers(g, "ghost_cycle", GHOST[:3] + (0.5,), self.frame_id, stamp))
