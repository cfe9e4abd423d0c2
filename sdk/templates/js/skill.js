// @NAME@: count the visible objects matching a name. A lightplanner skill in JavaScript.
//
// jco componentize builds it against the `perception-pack` world of wit/since_v0.2.0/skill.wit (the pack
// can look, not move) with every WASI feature disabled: `lightplanner build .` writes
// build/@PACK@.wasm. The host has validated the arguments against @NAME@.json before
// `invoke` runs; PARAMETERS must stay equal to that file's "parameters".

import { detect } from 'lightplanner:skill/perception@0.2.0';

const NAME = '@NAME@';
const DESCRIPTION =
  'Count the visible objects matching a name. Returns how many were found and their ' +
  'bounding boxes [x0, y0, x1, y1] in pixels.';
const PARAMETERS = {
  type: 'object',
  additionalProperties: false,
  properties: {
    object: {
      type: 'string',
      minLength: 1,
      maxLength: 64,
      description: 'What to count, e.g. "block" or "red block".',
    },
  },
  required: ['object'],
};

const failed = (feedback) => ({ status: 'failed', result: undefined, feedback });

export const skill = {
  listSkills() {
    return [{ name: NAME, description: DESCRIPTION, parameters: JSON.stringify(PARAMETERS) }];
  },

  invoke(name, args) {
    if (name !== NAME) return failed(`this pack has no skill named '${name}'`);
    const query = JSON.parse(args).object;
    let found;
    try {
      found = detect(query);
    } catch (err) {
      // A WIT `result` error arrives as an exception whose payload is the capability-error.
      return failed(`detection failed: ${err.payload?.val ?? err}`);
    }
    if (found.length === 0) return failed(`no ${query} is visible`);
    const boxes = found.map((d) => [d.bbox.x0, d.bbox.y0, d.bbox.x1, d.bbox.y1].map(Math.round));
    const result = { count: found.length, boxes };
    return { status: 'success', result: JSON.stringify(result), feedback: `${found.length} ${query} found` };
  },
};
