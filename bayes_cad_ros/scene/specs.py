"""Typed specs of a scene file: what each section declares, as plain immutable data.

The section parsers (:mod:`bayes_cad_ros.scene.sections`) turn the YAML document into
these; :class:`~bayes_cad_ros.scene.scene.Scene` holds one field per section and builds
kinematic graphs from them.  Nothing here reads YAML or builds a graph.  Every spec keeps
the key path it came from (``path``), so later checks can name it in their errors.
"""

from dataclasses import dataclass, field
from ..core.distributions import Distribution
from ..core.expressions import Expr
from ..core.robots import SerialChain


@dataclass(frozen=True)
class HeaderSpec:
    """The ``scene:`` block."""

    name: str = "scene"
    root: str = "world"
    description: str = ""


@dataclass(frozen=True)
class UnknownSpec:
    """One unknown X: its prior, unit and the GA's search box and coding resolution."""

    name: str
    prior: Distribution
    unit: str = "m"                                 # "m" or "rad"
    bounds: tuple[float, float] | None = None      # None: the prior's support, or +-6 sigma
    resolution: float | None = None                # None: 1e-6 m, 1e-4 rad
    path: str = ""


@dataclass(frozen=True)
class FreeSpec:
    """One shared free variable L (integrated over by Monte Carlo)."""

    name: str
    prior: Distribution
    unit: str = "rad"
    path: str = ""


@dataclass(frozen=True)
class ConstraintSpec:
    """An inequality ``low <= expr <= high`` on the unknowns."""

    name: str
    expr: Expr | str                                # an affine expression, or a variable name
    low: float
    high: float
    path: str = ""


@dataclass(frozen=True)
class UrdfSourceSpec:
    """Where a URDF robot's chain came from: the text and the links it runs between (export keeps the file)."""

    xml: str
    base_link: str
    tip_link: str


@dataclass(frozen=True)
class RobotSpec:
    """A robot block: its chain and how its joints enter the problem.

    ``mode`` is ``"measured"`` (readings come with each contact) or ``"unknown"`` (the
    joint angles are unknowns: IK).  For an unknown-joint robot ``joint_unknowns`` and
    ``joint_limits`` are the unknowns and limit constraints its joints add.
    ``zero_prefix`` prefixes the names of its joint-zero free variables; ``zeros`` is
    False for ``joint_zero: none`` (no such variables: the zeros are unknowns inside the
    offsets, or the arm is taken as exact).  ``urdf`` is the source of a URDF robot.
    """

    name: str
    chain: SerialChain
    mode: str = "measured"                          # "measured" or "unknown"
    base_parent: str = "world"
    tool_frame: str = ""
    zero_prefix: str = ""
    joint_unknowns: tuple[UnknownSpec, ...] = ()
    joint_limits: tuple[ConstraintSpec, ...] = ()
    path: str = ""
    zeros: bool = True
    urdf: UrdfSourceSpec | None = None

    @property
    def base_frame(self) -> str:
        """Name of the robot's base frame."""
        return f"{self.name}/base"

    @property
    def frames(self) -> list[str]:
        """Frames the robot adds to the static graph (joints and tool only when its joints are unknowns)."""
        if self.mode != "unknown":
            return [self.base_frame]
        return [self.base_frame] + [f"{self.name}/{j.name}" for j in self.chain.all_joints] + [self.tool_frame]


@dataclass(frozen=True)
class LinkSpec:
    """A link between two frames or entities: pose expressions and laws on free parameters.

    ``unknowns`` are the unknowns a ``status:`` link declares (its X parameters).
    """

    name: str
    parent: str
    child: str
    pose: dict[str, Expr] = field(default_factory=dict)
    laws: dict[str, Distribution] = field(default_factory=dict)
    unknowns: tuple[UnknownSpec, ...] = ()
    path: str = ""


@dataclass(frozen=True)
class MeasurementSpec:
    """A measurement kind: touch-probe contacts of a robot's tool tip on named artefacts.

    ``artefacts`` are the entity names a contact may touch (its ``header.frame_id``):
    faces, spheres or cylinders; ``laws`` the relation's laws by name, of which each
    contact link takes its artefact's (``tz``: distance along a face normal; ``distance``:
    radial distance to a sphere or a cylinder).
    """

    name: str
    kind: str
    robot: str
    artefacts: tuple[str, ...]
    laws: dict[str, Distribution]
    prefix: str = "c"
    path: str = ""


@dataclass(frozen=True)
class TcpMapSpec:
    """The predicted tip error map of a self-calibration: a grid over a box, and the quantile reported."""

    volume: tuple[tuple[float, float], ...]         # ((x_lo, x_hi), (y_lo, y_hi), (z_lo, z_hi)), m
    shape: tuple[int, ...]                          # grid points per axis
    level: float = 0.95


@dataclass(frozen=True)
class ProblemSpec:
    """The ``problem:`` block: what is solved and what is reported."""

    kind: str = "calibration"                       # "calibration", "ik" or "self_calibration"
    estimate: tuple[str, ...] = ()                  # frames published as poses with covariance
    task: str | None = None                         # IK: the link whose precision is reported
    robot: str | None = None                        # self-calibration: the robot calibrated
    tcp_error_map: TcpMapSpec | None = None         # self-calibration: the predicted tip error map
    export_tool_link: str = "tool"                  # self-calibration: the probe tip's link in the exported URDF


@dataclass(frozen=True)
class SuggestSpec:
    """The ``suggest:`` block: where to touch next (issue 14) and when to stop.

    ``target`` is ``"all"`` (every unknown), a tuple of unknown names, or ``"tcp_error"``
    (self-calibration scenes: the predicted RMS tip error over the ``tcp_error_map`` volume);
    ``target_std`` the stop rule's target: one number for every target quantity, or per
    unknown name (metres or radians; ``tcp_error``: metres RMS).
    """

    target: str | tuple[str, ...] = "all"
    target_std: float | dict[str, float] | None = None
    n: int = 5                                      # suggestions returned (a greedy sequence)
    max_tilt: float = 0.7853981633974483            # rad: tool axis up to this from the inward normal
    stand_off: float = 0.020                        # m before the contact along the tool axis
    spacing: float = 0.06                           # m between candidate points
    seed: int = 0
    floor_z: float | None = None                    # a table's height in the root frame (None: no table)
    ik_starts: tuple[tuple[float, ...], ...] = ()   # IK start configurations (joint 1 is turned to each target)
    criterion: str = "excess"                       # 'excess', 'std' or 'information' (problems.suggest.score)
    path: str = "suggest"
