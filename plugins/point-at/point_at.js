// pointAt: hover the tool 10 cm above an object without grasping it, so a person watching
// sees which object is meant. A lightplanner skill in JavaScript.
//
// jco componentize builds it against the `motion-pack` world of wit/since_v0.2.0/skill.wit with every WASI
// feature disabled: `lightplanner build plugins/point-at`. The host has validated the
// arguments against schemas/skills/pointAt.json before `invoke` runs; PARAMETERS must stay
// equal to that file's "parameters". Reach is the host's to enforce: a target outside the
// robot's safety envelope comes back as a `denied` capability error, one the arm cannot reach
// as `refused`, and the skill reports either as a failure without moving.

import { pixelToPoint } from 'lightplanner:skill/perception@0.2.0';
import { moveLinear } from 'lightplanner:skill/arm@0.2.0';
import { log } from 'lightplanner:skill/log@0.2.0';

const NAME = 'pointAt';
const DESCRIPTION =
  'Move the tool 10 cm above an object without grasping it, to show a person which object is ' +
  'meant. Refused when the point above the object is out of the arm\'s reach.';
const coordinate = (maximum) => ({ type: 'number', minimum: 0, maximum });
const PARAMETERS = {
  type: 'object',
  additionalProperties: false,
  properties: {
    object: {
      type: 'string',
      minLength: 1,
      maxLength: 64,
      description: 'The object to point at, e.g. "bowl".',
    },
    box: {
      type: 'array',
      description: 'Bounding box [x0, y0, x1, y1] in image pixels, copied from a detection result.',
      'x-lightplanner-source': 'detection',
      prefixItems: [coordinate(640), coordinate(480), coordinate(640), coordinate(480)],
      items: false,
      minItems: 4,
      maxItems: 4,
    },
  },
  required: ['object', 'box'],
};
// Height of the tool above the object's top, metres.
const HOVER = 0.1;
const SPEED = 0.2;

const failed = (feedback) => ({ status: 'failed', result: undefined, feedback });
// A WIT `result` error arrives as an exception whose payload is the capability-error variant.
const reason = (err) => (err && err.payload ? `${err.payload.tag}: ${err.payload.val}` : String(err));

function pointAt(object, [x0, y0, x1, y1]) {
  let top;
  try {
    top = pixelToPoint((x0 + x1) / 2, (y0 + y1) / 2);
  } catch (err) {
    return failed(`no depth at the centre of the ${object}'s box (${reason(err)})`);
  }
  const target = { x: top.x, y: top.y, z: top.z + HOVER, roll: Math.PI, pitch: 0, yaw: 0 };
  try {
    moveLinear(target, SPEED);
  } catch (err) {
    return failed(`cannot point at the ${object}: the point above it is out of reach (${reason(err)})`);
  }
  log('info', `pointAt ${object}: tool at (${target.x.toFixed(3)}, ${target.y.toFixed(3)}, ${target.z.toFixed(3)})`);
  const at = [target.x, target.y, target.z].map((v) => Math.round(v * 1000) / 1000);
  return {
    status: 'success',
    result: JSON.stringify({ object, tool: at }),
    feedback: `pointing at the ${object} from ${HOVER * 100} cm above it`,
  };
}

export const skill = {
  listSkills() {
    return [{ name: NAME, description: DESCRIPTION, parameters: JSON.stringify(PARAMETERS) }];
  },

  invoke(name, args) {
    if (name !== NAME) return failed(`this pack has no skill named '${name}'`);
    const { object, box } = JSON.parse(args);
    return pointAt(object, box);
  },
};
