"""measure: an object's metric footprint and height from the depth map. A lightplanner skill
in Python.

componentize-py builds it against the `perception-pack` world of wit/since_v0.2.0/skill.wit (the pack can
look, not move) with WASI stubbed out: `lightplanner build plugins/measure`. The host has
validated the arguments against schemas/skills/measure.json before `invoke` runs; PARAMETERS
must stay equal to that file's "parameters" (`lightplanner check` compares them).

How: the depth at the box centre is the distance from the camera to the object's top; a box
side of n pixels at depth d spans n * d / f metres (pinhole camera, focal length f in pixels,
looking straight down). The height is the robot-frame z of the point under the box centre
(the table top is z = 0).
"""

import json

from componentize_py_types import Err
from wit_world import exports
from wit_world.exports.skill import SkillInfo
from wit_world.imports import log, perception
from wit_world.imports.types import Level, Outcome, Status

NAME = "measure"
DESCRIPTION = (
    "Measure an object from the depth map: its footprint (width across the image, depth along "
    "it) and height in centimetres, so sizes can be compared in real units rather than pixels."
)
BOX = {
    "type": "array",
    "description": "Bounding box [x0, y0, x1, y1] in image pixels, copied from a detection result.",
    "x-lightplanner-source": "detection",
    "prefixItems": [
        {"type": "number", "minimum": 0, "maximum": 640},
        {"type": "number", "minimum": 0, "maximum": 480},
        {"type": "number", "minimum": 0, "maximum": 640},
        {"type": "number", "minimum": 0, "maximum": 480},
    ],
    "items": False,
    "minItems": 4,
    "maxItems": 4,
}
PARAMETERS = {
    "type": "object",
    "additionalProperties": False,
    "properties": {
        "object": {
            "type": "string",
            "minLength": 1,
            "maxLength": 64,
            "description": 'The object to measure, e.g. "red block".',
        },
        "box": BOX,
    },
    "required": ["object", "box"],
}


def failed(feedback):
    return Outcome(status=Status.FAILED, result=None, feedback=feedback)


def reason(err):
    """The text of a capability-error (every case carries one)."""
    return f"{type(err.value).__name__.split('_')[-1].lower()}: {err.value.value}"


def measure(name, box):
    x0, y0, x1, y1 = box
    if x1 <= x0 or y1 <= y0:
        return failed(f"the box {box} is empty: copy the box of a detection")
    u, v = (x0 + x1) / 2, (y0 + y1) / 2
    try:
        depth = perception.depth_at(u, v)
        top = perception.pixel_to_point(u, v)
    except Err as err:
        return failed(f"no depth at the centre of the {name}'s box ({reason(err)})")
    if top.z < 0.003:
        return failed(f"the centre of the box is the table itself, not the {name}: detect it again")
    camera = perception.camera()
    width = (x1 - x0) * depth / camera.fx
    length = (y1 - y0) * depth / camera.fy
    cm = lambda metres: round(metres * 100, 1)  # noqa: E731
    result = {
        "object": name,
        "width_cm": cm(width),
        "depth_cm": cm(length),
        "height_cm": cm(top.z),
        "footprint_cm2": round(width * length * 1e4, 1),
        "centre": [round(top.x, 3), round(top.y, 3), round(top.z, 3)],
    }
    log.log(Level.DEBUG, f"measure {name}: depth {depth:.3f} m at ({u:.0f}, {v:.0f})")
    feedback = (
        f"the {name} is {result['width_cm']} x {result['depth_cm']} cm "
        f"and {result['height_cm']} cm high"
    )
    return Outcome(status=Status.SUCCESS, result=json.dumps(result), feedback=feedback)


class Skill(exports.Skill):
    def list_skills(self):
        return [SkillInfo(name=NAME, description=DESCRIPTION, parameters=json.dumps(PARAMETERS))]

    def invoke(self, name, args):
        if name != NAME:
            return failed(f"this pack has no skill named '{name}'")
        parsed = json.loads(args)
        return measure(parsed["object"], parsed["box"])
