"""RViz / Foxglove markers of a solution: workcell geometry, contacts, arms, and ghosts.

Namespaces and ids are stable between updates (``geometry``, ``contacts``, ``robot``,
``ghosts``; ids by entity index), so displays replace markers instead of flickering.
Ghosts are translucent copies of the uncertain entities at sampled poses (paper 5.2.2);
in ``cycle`` mode one ghost set is published at a time at a set rate, the paper's display.
"""

import numpy as np
from geometry_msgs.msg import Point, Vector3
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from ..api import ghost_kind, scene_geometry
from .conversions import matrix_to_pose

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


def _point(v):
    return Point(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _polygon(m, p, color):
    P = np.asarray(p["points"])
    for i in range(1, len(P) - 1):                       # fan triangulation (convex)
        m.points.extend(_point(v) for v in (P[0], P[i], P[i + 1]))
    m.color = _color(color)


def _sphere(m, p, color):
    m.pose.position = _point(p["center"])
    d = 2.0 * float(p["radius"])
    m.scale = Vector3(x=d, y=d, z=d)
    m.color = _color(color)


def _cylinder(m, p, color):
    m.pose = matrix_to_pose(np.asarray(p["pose"]))
    d = 2.0 * float(p["radius"])
    m.scale = Vector3(x=d, y=d, z=float(p["length"]))
    m.color = _color(color)


def _points(m, p, color):
    m.scale = Vector3(x=0.01, y=0.01, z=0.01)
    m.points = [_point(v) for v in p["points"]]
    m.color = _color(CONTACT)


def _chain(m, p, color):
    m.scale = Vector3(x=0.02, y=0.0, z=0.0)
    m.points = [_point(v) for v in p["points"]]
    m.color = _color(ROBOT)


# primitive kind (problems.display) -> marker type, filler, and namespace when drawn as "geometry"
KINDS = {"polygon": (Marker.TRIANGLE_LIST, _polygon, "geometry"), "sphere": (Marker.SPHERE, _sphere, "geometry"),
         "cylinder": (Marker.CYLINDER, _cylinder, "geometry"), "points": (Marker.SPHERE_LIST, _points, "contacts"),
         "chain": (Marker.LINE_STRIP, _chain, "robot")}


def primitive_markers(prims, ns, color, frame_id, stamp, id0=0):
    """Return the markers of a primitive list (:mod:`bayes_cad_ros.problems.display`).

    Parameters
    ----------
    prims : list of dict
        Primitives; marker ``k`` gets id ``id0 + k``.
    ns : str
        Namespace; in ``geometry``, contact points and arms get their own (``contacts``, ``robot``).
    color : tuple of 4 floats
        RGBA of the solid shapes.
    frame_id : str
    stamp : builtin_interfaces/Time

    Returns
    -------
    list of visualization_msgs/Marker
    """
    out = []
    for k, p in enumerate(prims):
        mtype, fill, own_ns = KINDS[p["kind"]]
        m = _base(ns if ns != "geometry" else own_ns, id0 + k, mtype, frame_id, stamp)
        fill(m, p, color)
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
