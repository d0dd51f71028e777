"""An instruction kind added from outside the project's code: "inspect this place".

The person asks the robot to have a close look at something — a pillar, a bench, a doorway. This
file is the whole kind: the worked example of "Adding an instruction kind" (docs/planner.md,
docs/explorer.md, docs/hmi.md), added end to end by tests/test_instruction_kinds.py. Its one
registration is a configuration line that every service reads::

    srs launch deploy/local.toml --set 'instructions.kinds=["tests.kinds.inspect"]'

- place: a circle of 2 to 6 m around the thing; its centre may lie inside an obstacle (it may be the
  thing itself), an area (polygon) is refused;
- planner: a final, attractive Gaussian of the distance to the circle (selection only, 300 m, far
  above the search reward's ~35 m), so the robot ends its paths inside the circle; the nearest point
  of a disc lies on the line to its centre, so it drives in facing the centre;
- explorer: the circle is claimed while the inspection lasts (belief 0), so the search reward does
  not pull the robot there a second time;
- done once the robot is inside the circle with the centre within ±45° of its heading (`centre_in_view`);
- it lasts 90 s unless the person says otherwise: a look that has not happened by then is stale.
"""

from __future__ import annotations

import math

from common.contract.instructions import InstructionKind, Motion, PlannerSource, ShapeRule

# The robot's camera sees ±45° around its heading.
FIELD_OF_VIEW = math.radians(90.0)


def centre_in_view(instruction, motion: Motion) -> str:
    """Done when the robot is inside the circle and its centre is within the field of view."""
    cx, cy = instruction.shape.centroid()
    if math.hypot(cx - motion.x, cy - motion.y) > instruction.shape.r:
        return ""
    off_heading = math.remainder(math.atan2(cy - motion.y, cx - motion.x) - motion.theta, 2 * math.pi)
    return "the robot looked at the place" if abs(off_heading) <= FIELD_OF_VIEW / 2 else ""


KINDS = (
    InstructionKind(
        "inspect", "Inspect", "Inspect this place", (0, 150, 136),
        ShapeRule(polygon=False, min_radius=2.0, max_radius=6.0),
        default_ttl_s=90.0,
        source=PlannerSource("attractive", "sel", "final", "gaussian", 300.0, {"sigma": 5.0}),
        completion=centre_in_view,
        belief="claim",
    ),
)
