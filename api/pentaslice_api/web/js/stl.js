// STL files into flat arrays (pure: no DOM, no three.js). Binary STL keeps each triangle's two
// attribute bytes: our model.stl stores the five-axis component index + 1 there (0: no component).

const HEADER_BYTES = 84;
const TRIANGLE_BYTES = 50;

export class StlError extends Error {}

function isBinary(view) {
  if (view.byteLength < HEADER_BYTES) return false;
  const count = view.getUint32(80, true);
  return HEADER_BYTES + count * TRIANGLE_BYTES === view.byteLength;
}

function bounds(positions) {
  const min = [Infinity, Infinity, Infinity];
  const max = [-Infinity, -Infinity, -Infinity];
  for (let i = 0; i < positions.length; i += 3) {
    for (let k = 0; k < 3; k++) {
      const v = positions[i + k];
      if (v < min[k]) min[k] = v;
      if (v > max[k]) max[k] = v;
    }
  }
  return [min, max];
}

function parseBinary(view) {
  const count = view.getUint32(80, true);
  const positions = new Float32Array(count * 9);
  const attributes = new Uint16Array(count);
  for (let t = 0; t < count; t++) {
    const base = HEADER_BYTES + t * TRIANGLE_BYTES + 12; // skip the facet normal
    for (let k = 0; k < 9; k++) positions[t * 9 + k] = view.getFloat32(base + k * 4, true);
    attributes[t] = view.getUint16(base + 36, true);
  }
  return { positions, attributes };
}

function parseAscii(text) {
  const numbers = [];
  const vertex = /vertex\s+(\S+)\s+(\S+)\s+(\S+)/g;
  for (let m = vertex.exec(text); m; m = vertex.exec(text)) numbers.push(Number(m[1]), Number(m[2]), Number(m[3]));
  if (numbers.length === 0 || numbers.length % 9 !== 0) {
    throw new StlError("the file is neither a binary STL nor an ASCII STL with whole facets");
  }
  return { positions: Float32Array.from(numbers), attributes: new Uint16Array(numbers.length / 9) };
}

/**
 * Parse STL bytes: {positions: Float32Array (9 floats a triangle, mm), attributes: Uint16Array (one a
 * triangle), bounds: [[minx, miny, minz], [maxx, maxy, maxz]]}. Throws StlError on a file it cannot read.
 */
export function parseStl(buffer) {
  const view = new DataView(buffer);
  let parsed;
  if (isBinary(view)) parsed = parseBinary(view);
  else {
    const head = new TextDecoder().decode(new Uint8Array(buffer, 0, Math.min(buffer.byteLength, 512)));
    if (!/^\s*solid/i.test(head)) throw new StlError("the file is not an STL (no binary triangle count, no 'solid')");
    parsed = parseAscii(new TextDecoder().decode(buffer));
  }
  if (parsed.positions.some((v) => !Number.isFinite(v))) throw new StlError("the STL has a vertex that is not a number");
  if (parsed.attributes.length === 0) throw new StlError("the STL has no triangles");
  return { ...parsed, bounds: bounds(parsed.positions) };
}

/** Rotate positions in place about X, then Y, then Z (degrees), like orient.rotate_deg. */
export function rotateXYZ(positions, [rx, ry, rz]) {
  const [a, b, c] = [rx, ry, rz].map((d) => (d * Math.PI) / 180);
  const [ca, sa, cb, sb, cc, sc] = [Math.cos(a), Math.sin(a), Math.cos(b), Math.sin(b), Math.cos(c), Math.sin(c)];
  for (let i = 0; i < positions.length; i += 3) {
    let x = positions[i];
    let y = positions[i + 1];
    let z = positions[i + 2];
    [y, z] = [ca * y - sa * z, sa * y + ca * z];
    [x, z] = [cb * x + sb * z, -sb * x + cb * z];
    [x, y] = [cc * x - sc * y, sc * x + cc * y];
    positions[i] = x;
    positions[i + 1] = y;
    positions[i + 2] = z;
  }
  return positions;
}

/** Centroid of each component's triangles (attribute - 1), by area: Map index -> [x, y, z]. */
export function componentCentroids(positions, attributes) {
  const sums = new Map();
  for (let t = 0; t < attributes.length; t++) {
    if (!attributes[t]) continue;
    const o = t * 9;
    const ux = positions[o + 3] - positions[o];
    const uy = positions[o + 4] - positions[o + 1];
    const uz = positions[o + 5] - positions[o + 2];
    const vx = positions[o + 6] - positions[o];
    const vy = positions[o + 7] - positions[o + 1];
    const vz = positions[o + 8] - positions[o + 2];
    const area = Math.hypot(uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx) / 2;
    const s = sums.get(attributes[t] - 1) || [0, 0, 0, 0];
    for (let k = 0; k < 3; k++) s[k] += (area * (positions[o + k] + positions[o + 3 + k] + positions[o + 6 + k])) / 3;
    s[3] += area;
    sums.set(attributes[t] - 1, s);
  }
  const out = new Map();
  for (const [index, s] of sums) if (s[3] > 0) out.set(index, [s[0] / s[3], s[1] / s[3], s[2] / s[3]]);
  return out;
}
