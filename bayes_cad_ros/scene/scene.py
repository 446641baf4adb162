"""A loaded scene (one typed spec per section) and the kinematic graphs it builds.

:class:`Scene` is data: what :func:`~bayes_cad_ros.scene.loader.load_scene` parsed.
:class:`GraphBuilder` turns it into a :class:`~bayes_cad_ros.core.graph.KinematicGraph`
(the static part at once, then one arm chain and contact cycle per contact), so the node
can grow one graph as contacts arrive and an offline solve builds the same graph at once.
"""

from collections.abc import Iterable
from dataclasses import dataclass, field

from ..core.geometry import Entity
from ..core.graph import KinematicGraph, Link
from ..core.poses import PARAMS
from ..core.solver import SolverOptions
from ..problems.contacts import Contact, ContactValidator, screen_contacts
from ..problems.touch import touch_law_name
from .specs import (ConstraintSpec, FreeSpec, HeaderSpec, LinkSpec, MeasurementSpec, ProblemSpec, RobotSpec,
                    SuggestSpec, UnknownSpec)


@dataclass(frozen=True)
class Scene:
    """A loaded scene: one field per top-level section of the file.

    Attributes
    ----------
    file : str
        Where it was read from (error messages).
    header, unknowns, free, robots, entities, links, constraints, measurements, problem, solver, suggest
        The sections' specs (see :mod:`bayes_cad_ros.scene.specs`); ``entities`` maps a name
        to its engine entity (:mod:`bayes_cad_ros.core.geometry`), ``solver`` is the
        scene's :class:`~bayes_cad_ros.core.solver.SolverOptions`.
    """

    file: str
    header: HeaderSpec = field(default_factory=HeaderSpec)
    unknowns: tuple[UnknownSpec, ...] = ()
    free: tuple[FreeSpec, ...] = ()
    robots: dict[str, RobotSpec] = field(default_factory=dict)
    entities: dict[str, Entity] = field(default_factory=dict)
    links: tuple[LinkSpec, ...] = ()
    constraints: tuple[ConstraintSpec, ...] = ()
    measurements: MeasurementSpec | None = None
    problem: ProblemSpec = field(default_factory=ProblemSpec)
    solver: SolverOptions = field(default_factory=SolverOptions)
    suggest: SuggestSpec | None = None              # where to touch next (issue 14)

    # ------------------------------------------------------------------ derived views
    @property
    def name(self) -> str:
        """Return the scene's name, from its ``scene:`` block."""
        return self.header.name

    @property
    def root(self) -> str:
        """The root frame."""
        return self.header.root

    @property
    def all_unknowns(self) -> list[UnknownSpec]:
        """Every unknown in declaration order: the section's, unknown joints', status links'."""
        out = list(self.unknowns)
        for r in self.robots.values():
            out += r.joint_unknowns
        for lk in self.links:
            out += lk.unknowns
        return out

    @property
    def all_constraints(self) -> list[ConstraintSpec]:
        """Every inequality: unknown joints' limits, then the section's."""
        return [c for r in self.robots.values() for c in r.joint_limits] + list(self.constraints)

    @property
    def joint_names(self) -> list[str]:
        """Joint names a contact must carry (the measured robot's; empty without measurements)."""
        m = self.measurements
        return [] if m is None else list(self.robots[m.robot].chain.joint_names)

    @property
    def validator(self) -> ContactValidator:
        """The contact validator of this scene (what the node and the command line both use)."""
        m = self.measurements
        return ContactValidator(None if m is None else m.artefacts, self.joint_names)

    @property
    def arms(self) -> list[RobotSpec]:
        """Robots whose joint angles are unknowns (IK), in declaration order."""
        return [r for r in self.robots.values() if r.mode == "unknown"]

    # ------------------------------------------------------------------ graphs
    def builder(self) -> "GraphBuilder":
        """Return a builder holding the static graph, to which contacts are added one by one."""
        return GraphBuilder(self)

    def graph(self, contacts: Iterable[Contact] = ()) -> KinematicGraph:
        """Return the kinematic graph with ``contacts`` added.

        Contacts are screened as the node screens them (:func:`~bayes_cad_ros.problems.contacts.screen_contacts`):
        duplicates skipped, any other bad contact a
        :class:`~bayes_cad_ros.problems.contacts.ContactError`.
        """
        b = GraphBuilder(self)
        for c in screen_contacts(contacts, self.validator)[0]:
            b.add_contact(c)
        return b.graph

    def check(self) -> dict[str, int]:
        """Build and compile the static graph; returns its complexity report."""
        return self.graph().complexity()


class GraphBuilder:
    """The kinematic graph of a scene, grown one contact at a time.

    Attributes
    ----------
    graph : KinematicGraph
    zero_vars : dict of str to list of str
        Per robot with joint-zero free variables, their names (none for ``joint_zero: none``).
    contacts : int
        Contacts added so far (the next one's index).
    """

    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        self.graph = KinematicGraph(scene.root)
        self.zero_vars: dict[str, list[str]] = {}
        self.contacts = 0
        self._static()

    def _static(self) -> None:
        g, sc = self.graph, self.scene
        for u in sc.all_unknowns:
            g.add_unknown(u.name, u.prior, unit=u.unit, bounds=u.bounds, resolution=u.resolution)
        for f in sc.free:
            g.add_free(f.name, f.prior, unit=f.unit)
        for r in sc.robots.values():
            if r.zeros:
                self.zero_vars[r.name] = r.chain.declare_zeros(g, prefix=r.zero_prefix)
        for c in sc.all_constraints:
            g.add_constraint(c.name, c.expr, c.low, c.high)
        for r in sc.robots.values():
            g.attach(r.base_parent, r.base_frame, Link(r.base_frame, pose=dict(zip(PARAMS, r.chain.base.tolist()))))
            if r.mode == "unknown":
                r.chain.add_to_graph(g, r.name, r.chain.joint_names, base_frame=r.base_frame,
                                     zero_vars=self.zero_vars.get(r.name), tool_frame=r.tool_frame)
        for lk in sc.links:
            g.attach(sc.entities.get(lk.parent, lk.parent), sc.entities.get(lk.child, lk.child),
                     Link(lk.name, pose=dict(lk.pose), laws=dict(lk.laws)))
        for ent in sc.entities.values():
            g.add_frame(ent.frame, ent)

    def add_contact(self, contact: Contact) -> int:
        """Add one validated contact's arm chain and contact link; returns its index.

        The contact link takes the relation of the touched artefact: point-on-face (law
        ``tz``), point-on-sphere or point-on-cylinder (law ``distance``), added by
        :func:`~bayes_cad_ros.problems.self_calibration.add_contact` (the path the Python
        problems take too).

        Parameters
        ----------
        contact : Contact
            Checked by the scene's :attr:`Scene.validator` (a known artefact, every joint read).

        Returns
        -------
        int
            The contact's index ``k``: its frames are ``<prefix>k/...``.
        """
        from ..problems.self_calibration import add_contact      # lazy: a scene without contacts (`check`) needs none
        m = self.scene.measurements
        if m is None:
            raise ValueError(f"{self.scene.file}: the scene declares no measurements")
        robot = self.scene.robots[m.robot]
        k = self.contacts
        entity = self.scene.entities[contact.face]
        add_contact(self.graph, robot.chain, {contact.face: entity}, contact, k,
                    laws={contact.face: m.laws[touch_law_name(entity)]}, base_frame=robot.base_frame, prefix=m.prefix,
                    zero_vars=self.zero_vars.get(robot.name))
        self.contacts += 1
        return k
