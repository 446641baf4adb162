"""The relation a touch of the probe tip on an artefact takes, by the artefact's entity type.

Point-on-face: the distance along the face normal (law ``tz``); point-on-sphere and
point-on-cylinder: the radial distance (law ``distance``).  Apart from
:mod:`~bayes_cad_ros.problems.self_calibration`, which adds the contacts, so that loading a
scene (``bayes-cad check``) validates its measurements without the self-calibration problem.
"""

from ..core.distributions import Distribution
from ..core.geometry import Cylinder, Entity, Face, Sphere

# the law's name by entity type
TOUCH_LAWS: dict[type, str] = {Face: "tz", Sphere: "distance", Cylinder: "distance"}


def touch_law_name(artefact: Entity) -> str:
    """Return the name of the law a touch on ``artefact`` takes (``tz`` or ``distance``); ValueError otherwise."""
    for kind, law in TOUCH_LAWS.items():
        if isinstance(artefact, kind):
            return law
    raise ValueError(f"artefact {artefact.name!r}: a touch needs a face, sphere or cylinder, got a {artefact.kind}")


def contact_laws(artefact: Entity, law: Distribution) -> dict[str, Distribution]:
    """Return the relation laws of a touch on ``artefact``: distance along the normal, or radial distance."""
    return {touch_law_name(artefact): law}
