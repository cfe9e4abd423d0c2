"""@NAME@: count the visible objects matching a name. A lightplanner skill in Python.

componentize-py builds it against the `perception-pack` world of wit/since_v0.2.0/skill.wit (the pack can
look, not move): `lightplanner build .` writes build/@PACK@.wasm. The host has validated the
arguments against @NAME@.json before `invoke` runs; PARAMETERS below must stay equal to that
file's "parameters" (`lightplanner check` compares them).
"""

import json

from componentize_py_types import Err
from wit_world import exports
from wit_world.exports.skill import SkillInfo
from wit_world.imports import perception
from wit_world.imports.types import Outcome, Status

NAME = "@NAME@"
DESCRIPTION = (
    "Count the visible objects matching a name. Returns how many were found and their "
    "bounding boxes [x0, y0, x1, y1] in pixels."
)
PARAMETERS = {
    "type": "object",
    "additionalProperties": False,
    "properties": {
        "object": {
            "type": "string",
            "minLength": 1,
            "maxLength": 64,
            "description": 'What to count, e.g. "block" or "red block".',
        }
    },
    "required": ["object"],
}


def failed(feedback):
    return Outcome(status=Status.FAILED, result=None, feedback=feedback)


class Skill(exports.Skill):
    def list_skills(self):
        return [SkillInfo(name=NAME, description=DESCRIPTION, parameters=json.dumps(PARAMETERS))]

    def invoke(self, name, args):
        if name != NAME:
            return failed(f"this pack has no skill named '{name}'")
        query = json.loads(args)["object"]
        try:
            found = perception.detect(query)
        except Err as err:
            return failed(f"detection failed: {err.value.value}")
        if not found:
            return failed(f"no {query} is visible")
        boxes = [[round(d.bbox.x0), round(d.bbox.y0), round(d.bbox.x1), round(d.bbox.y1)] for d in found]
        result = {"count": len(found), "boxes": boxes}
        return Outcome(status=Status.SUCCESS, result=json.dumps(result), feedback=f"{len(found)} {query} found")
