// Colours of the preview, shared by the 3D and 2D views and their legend.

const ROLE_COLOURS = {
  "WALL-OUTER": 0xd9480f,
  "WALL-INNER": 0xf59f00,
  "GAP-FILL": 0x2b8a3e,
  SKIN: 0x1971c2,
  FILL: 0xc2255c,
  SUPPORT: 0x5f3dc4,
  "SUPPORT-INTERFACE": 0x9c36b5,
  SKIRT: 0x0c8599,
  OTHER: 0x495057,
};

const SPARE = [0x868e96, 0x74b816, 0xe8590c, 0x3bc9db];

const COMPONENT_COLOURS = [0x1c7ed6, 0xe8590c, 0x37b24d, 0xae3ec9, 0xf59f00, 0x0ca678, 0xd6336c, 0x4263eb, 0x74b816, 0x845ef7];

export function roleColour(name) {
  if (name in ROLE_COLOURS) return ROLE_COLOURS[name];
  let hash = 0;
  for (const ch of String(name)) hash = (hash * 31 + ch.charCodeAt(0)) >>> 0;
  return SPARE[hash % SPARE.length];
}

export function componentColour(index) {
  return COMPONENT_COLOURS[((index % COMPONENT_COLOURS.length) + COMPONENT_COLOURS.length) % COMPONENT_COLOURS.length];
}

export function css(hex) {
  return `#${hex.toString(16).padStart(6, "0")}`;
}

export const TRAVEL_CSS = "#9aa3ad";
