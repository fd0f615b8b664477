// G-code text into line segments by layer and role, in part coordinates (pure: no DOM, no three.js).
//
// Our writer marks layers (;LAYER:i ;Z:z), roles (;TYPE:WALL-OUTER...) and five-axis components
// (;COMPONENT:i A=.. C=..); moves are G0/G1 X Y Z E F, G2/G3 arcs (I J, or R), A and C on a table
// machine. A byte range may start in the middle of the file, so the position starts unknown and
// segments from an unknown point are dropped until the first absolute move sets it.
//
// Table kinematics (xyzac-trt, pentaslice_contracts/profiles.py): the nozzle tip for part point p
// is q = a + Rx(sA*A) ((c - a) + Rz(sC*C) (p - c)); back to the part:
// p = c + Rz(-sC*C) (Rx(-sA*A) (q - a) - (c - a)).

/** The roles our writer emits, in legend order; others are added as they are met. */
export const KNOWN_ROLES = ["WALL-OUTER", "WALL-INNER", "GAP-FILL", "SKIN", "FILL", "SUPPORT", "SUPPORT-INTERFACE", "SKIRT"];
export const UNKNOWN_ROLE = "OTHER";

const ARC_MAX_STEP_RAD = Math.PI / 18;
const ARC_MAX_CHORD_MM = 0.5;
const ARC_MAX_PIECES = 256;

/**
 * What the file's header says: {relativeE: true | false | null, kinematics, layerCount | null}.
 * `text` is the start of the file (anything up to the first ;LAYER: is enough).
 */
export function readHeader(text) {
  let relativeE = null;
  let kinematics = null;
  let layerCount = null;
  for (const raw of text.split(/\r?\n/)) {
    const line = raw.trim();
    if (line.startsWith(";LAYER:")) break;
    if (line.startsWith("; pentaslice:kinematics")) {
      kinematics = kinematicsFromHeader(line.slice("; pentaslice:kinematics".length).trim());
    } else if (line.startsWith(";LAYER_COUNT:")) {
      layerCount = Number(line.slice(13));
    } else {
      const code = line.split(";")[0].trim().split(/\s+/)[0].toUpperCase();
      if (code === "M83") relativeE = true;
      else if (code === "M82") relativeE = false;
    }
  }
  return { relativeE, kinematics, layerCount: Number.isFinite(layerCount) ? layerCount : null };
}

function kinematicsFromHeader(text) {
  try {
    const data = JSON.parse(text);
    if (data.type === "xyzac-trt") {
      return {
        kind: "xyzac-trt",
        a_axis_point_mm: data.a_axis_point,
        c_axis_point_mm: data.c_axis_point,
        a_sign: data.a_sign,
        c_sign: data.c_sign,
      };
    }
    return { kind: data.type || "xyz" };
  } catch {
    return { kind: text.includes("xyzac") ? "xyzac-trt" : "xyz" };
  }
}

/**
 * The affine map machine -> part coordinates for table angles (A, C) in degrees:
 * {m: 9 numbers, row-major 3x3, t: 3 numbers} with p = m q + t; identity for xyz kinematics.
 */
export function machineToPart(kinematics, aDeg, cDeg) {
  if (!kinematics || kinematics.kind !== "xyzac-trt") return { m: [1, 0, 0, 0, 1, 0, 0, 0, 1], t: [0, 0, 0] };
  const a = kinematics.a_axis_point_mm;
  const c = kinematics.c_axis_point_mm;
  const ta = (-kinematics.a_sign * aDeg * Math.PI) / 180;
  const tc = (-kinematics.c_sign * cDeg * Math.PI) / 180;
  const [ca, sa, cc, sc] = [Math.cos(ta), Math.sin(ta), Math.cos(tc), Math.sin(tc)];
  const rx = [1, 0, 0, 0, ca, -sa, 0, sa, ca];
  const rz = [cc, -sc, 0, sc, cc, 0, 0, 0, 1];
  const m = multiply(rz, rx);
  // p = Rz (Rx (q - a) - (c - a)) + c = M q - M a - Rz (c - a) + c
  const ma = apply(m, a);
  const rzca = apply(rz, [c[0] - a[0], c[1] - a[1], c[2] - a[2]]);
  return { m, t: [c[0] - ma[0] - rzca[0], c[1] - ma[1] - rzca[1], c[2] - ma[2] - rzca[2]] };
}

function multiply(p, q) {
  const out = new Array(9).fill(0);
  for (let i = 0; i < 3; i++) for (let j = 0; j < 3; j++) for (let k = 0; k < 3; k++) out[i * 3 + j] += p[i * 3 + k] * q[k * 3 + j];
  return out;
}

function apply(m, v) {
  return [m[0] * v[0] + m[1] * v[1] + m[2] * v[2], m[3] * v[0] + m[4] * v[1] + m[5] * v[2], m[6] * v[0] + m[7] * v[1] + m[8] * v[2]];
}

/** A Float32Array that grows as segments are pushed (6 floats each: start xyz, end xyz). */
class SegmentBuffer {
  constructor(capacity = 4096) {
    this.data = new Float32Array(capacity * 6);
    this.length = 0;
  }

  push(x0, y0, z0, x1, y1, z1) {
    if (this.length + 6 > this.data.length) {
      const bigger = new Float32Array(this.data.length * 2);
      bigger.set(this.data);
      this.data = bigger;
    }
    const d = this.data;
    const n = this.length;
    d[n] = x0;
    d[n + 1] = y0;
    d[n + 2] = z0;
    d[n + 3] = x1;
    d[n + 4] = y1;
    d[n + 5] = z1;
    this.length = n + 6;
  }

  take() {
    const out = this.data.slice(0, this.length);
    this.length = 0;
    return out;
  }
}

class ByteBuffer {
  constructor(capacity = 4096) {
    this.data = new Uint8Array(capacity);
    this.length = 0;
  }

  push(v) {
    if (this.length === this.data.length) {
      const bigger = new Uint8Array(this.data.length * 2);
      bigger.set(this.data);
      this.data = bigger;
    }
    this.data[this.length++] = v;
  }

  take() {
    const out = this.data.slice(0, this.length);
    this.length = 0;
    return out;
  }
}

// Word letters we read, as char codes.
const G = 71;
const M = 77;
const X = 88;
const Y = 89;
const Z = 90;
const E = 69;
const A = 65;
const C = 67;
const I = 73;
const J = 74;
const R = 82;

/**
 * Turns G-code text into layers: feed() text in order (a chunk may end mid-line), finish() at the
 * end; each call returns the layers completed so far as
 * {index, zMm, heightMm, component, aDeg, cDeg, extrude: Float32Array (6 floats a segment, part mm),
 *  roles: Uint8Array (index into parser.roles, one a segment), travel: Float32Array}.
 * Moves before the first ;LAYER: (start G-code) are tracked but not returned.
 */
export class ToolpathParser {
  constructor({ relativeE = true, kinematics = { kind: "xyz" }, roles = KNOWN_ROLES, aDeg = 0, cDeg = 0 } = {}) {
    this.relativeE = relativeE;
    this.kinematics = kinematics;
    this.roles = [...roles];
    this.rest = "";
    this.x = NaN;
    this.y = NaN;
    this.z = NaN;
    this.e = NaN;
    this.a = aDeg;
    this.c = cDeg;
    this.absolute = true;
    this.role = this.roleIndex(UNKNOWN_ROLE);
    this.layer = null;
    this.component = null;
    this.extrude = new SegmentBuffer();
    this.extrudeRoles = new ByteBuffer();
    this.travel = new SegmentBuffer();
    this.setPose(aDeg, cDeg);
    this.done = [];
    this.words = new Float64Array(128).fill(NaN);
  }

  roleIndex(name) {
    let index = this.roles.indexOf(name);
    if (index < 0) {
      index = this.roles.length;
      this.roles.push(name);
    }
    return Math.min(index, 255);
  }

  setPose(aDeg, cDeg) {
    this.a = aDeg;
    this.c = cDeg;
    const { m, t } = machineToPart(this.kinematics, aDeg, cDeg);
    this.m = m;
    this.t = t;
    this.identity = !this.kinematics || this.kinematics.kind !== "xyzac-trt";
  }

  feed(text) {
    const all = this.rest + text;
    let start = 0;
    for (;;) {
      const end = all.indexOf("\n", start);
      if (end < 0) break;
      this.line(all, start, end);
      start = end + 1;
    }
    this.rest = all.slice(start);
    return this.drain();
  }

  finish() {
    if (this.rest) this.line(this.rest, 0, this.rest.length);
    this.rest = "";
    this.closeLayer();
    return this.drain();
  }

  drain() {
    const out = this.done;
    this.done = [];
    return out;
  }

  closeLayer() {
    if (this.layer === null) return;
    this.done.push({
      ...this.layer,
      component: this.component,
      aDeg: this.layer.aDeg,
      cDeg: this.layer.cDeg,
      extrude: this.extrude.take(),
      roles: this.extrudeRoles.take(),
      travel: this.travel.take(),
    });
    this.layer = null;
  }

  comment(text, from, to) {
    // text[from] is ';'
    if (text.startsWith(";TYPE:", from)) {
      this.role = this.roleIndex(text.slice(from + 6, to).trim());
    } else if (text.startsWith(";LAYER:", from)) {
      this.closeLayer();
      const index = Number(text.slice(from + 7, to));
      this.layer = { index, zMm: NaN, heightMm: NaN, aDeg: this.a, cDeg: this.c };
    } else if (this.layer && text.startsWith(";Z:", from)) {
      this.layer.zMm = Number(text.slice(from + 3, to));
      // On an xyz machine the layer's Z is the machine Z: a range that starts here knows it.
      if (this.identity && Number.isNaN(this.z)) this.z = this.layer.zMm;
    } else if (this.layer && text.startsWith(";HEIGHT:", from)) {
      this.layer.heightMm = Number(text.slice(from + 8, to));
    } else if (text.startsWith(";COMPONENT:", from)) {
      const body = text.slice(from + 11, to);
      this.component = Number(body.split(/\s/)[0]);
      const a = /A=(-?[\d.]+)/.exec(body);
      const c = /C=(-?[\d.]+)/.exec(body);
      if (a && c && this.layer) {
        this.layer.aDeg = Number(a[1]);
        this.layer.cDeg = Number(c[1]);
      }
    }
  }

  line(text, start, end) {
    let i = start;
    while (i < end && (text.charCodeAt(i) === 32 || text.charCodeAt(i) === 9)) i++;
    if (i >= end) return;
    if (text.charCodeAt(i) === 59) {
      let to = end;
      if (text.charCodeAt(to - 1) === 13) to--;
      this.comment(text, i, to);
      return;
    }
    const words = this.words;
    const seen = [];
    while (i < end) {
      const raw = text.charCodeAt(i);
      if (raw === 59 || raw === 40) break; // ';' or '(' starts a comment
      const ch = raw & ~32; // upper case
      if (ch >= 65 && ch <= 90) {
        let j = i + 1;
        while (j < end) {
          const d = text.charCodeAt(j);
          if ((d >= 48 && d <= 57) || d === 46 || d === 45 || d === 43) j++;
          else break;
        }
        words[ch] = Number(text.slice(i + 1, j));
        seen.push(ch);
        i = j;
      } else i++;
    }
    if (seen.length === 0) return;
    this.command(words);
    for (const ch of seen) words[ch] = NaN;
  }

  command(w) {
    if (!Number.isNaN(w[M])) {
      if (w[M] === 82) this.relativeE = false;
      else if (w[M] === 83) this.relativeE = true;
      return;
    }
    const code = w[G];
    if (Number.isNaN(code)) return;
    if (code === 90) this.absolute = true;
    else if (code === 91) this.absolute = false;
    else if (code === 92) {
      if (!Number.isNaN(w[E])) this.e = w[E];
      if (!Number.isNaN(w[X])) this.x = w[X];
      if (!Number.isNaN(w[Y])) this.y = w[Y];
      if (!Number.isNaN(w[Z])) this.z = w[Z];
    } else if (code === 0 || code === 1 || code === 2 || code === 3) this.move(code, w);
    else if (code === 28) {
      // Homing puts the nozzle somewhere we do not model: unknown until the next absolute move.
      this.x = this.y = this.z = NaN;
    }
  }

  target(value, current) {
    if (Number.isNaN(value)) return current;
    return this.absolute ? value : current + value;
  }

  extrudes(w) {
    const e = w[E];
    if (Number.isNaN(e)) return false;
    if (this.relativeE) return e > 0;
    const before = this.e;
    this.e = e;
    // An unknown E (a range from mid-file) counts a moving E word as extrusion.
    return Number.isNaN(before) ? true : e > before;
  }

  move(code, w) {
    const x0 = this.x;
    const y0 = this.y;
    const z0 = this.z;
    const x1 = this.target(w[X], x0);
    const y1 = this.target(w[Y], y0);
    const z1 = this.target(w[Z], z0);
    const a1 = Number.isNaN(w[A]) ? this.a : this.absolute ? w[A] : this.a + w[A];
    const c1 = Number.isNaN(w[C]) ? this.c : this.absolute ? w[C] : this.c + w[C];
    const extruding = code !== 0 && this.extrudes(w);
    const moved = x1 !== x0 || y1 !== y0 || z1 !== z0;
    const known = !Number.isNaN(x0) && !Number.isNaN(y0) && !Number.isNaN(z0);
    const knownAfter = !Number.isNaN(x1) && !Number.isNaN(y1) && !Number.isNaN(z1);
    if (this.layer && known && knownAfter && moved) {
      if (code === 2 || code === 3) this.arc(code, w, x0, y0, z0, x1, y1, z1, extruding);
      else this.segment(x0, y0, z0, x1, y1, z1, extruding);
    }
    this.x = x1;
    this.y = y1;
    this.z = z1;
    if (a1 !== this.a || c1 !== this.c) this.setPose(a1, c1);
  }

  segment(x0, y0, z0, x1, y1, z1, extruding) {
    const out = extruding ? this.extrude : this.travel;
    if (this.identity) out.push(x0, y0, z0, x1, y1, z1);
    else {
      const m = this.m;
      const t = this.t;
      out.push(
        m[0] * x0 + m[1] * y0 + m[2] * z0 + t[0],
        m[3] * x0 + m[4] * y0 + m[5] * z0 + t[1],
        m[6] * x0 + m[7] * y0 + m[8] * z0 + t[2],
        m[0] * x1 + m[1] * y1 + m[2] * z1 + t[0],
        m[3] * x1 + m[4] * y1 + m[5] * z1 + t[1],
        m[6] * x1 + m[7] * y1 + m[8] * z1 + t[2],
      );
    }
    if (extruding) this.extrudeRoles.push(this.role);
  }

  arc(code, w, x0, y0, z0, x1, y1, z1, extruding) {
    let cx;
    let cy;
    if (!Number.isNaN(w[I]) || !Number.isNaN(w[J])) {
      cx = x0 + (Number.isNaN(w[I]) ? 0 : w[I]);
      cy = y0 + (Number.isNaN(w[J]) ? 0 : w[J]);
    } else if (!Number.isNaN(w[R])) {
      const centre = arcCentreFromRadius(x0, y0, x1, y1, w[R], code === 2);
      if (!centre) {
        this.segment(x0, y0, z0, x1, y1, z1, extruding);
        return;
      }
      [cx, cy] = centre;
    } else {
      this.segment(x0, y0, z0, x1, y1, z1, extruding);
      return;
    }
    const radius = Math.hypot(x0 - cx, y0 - cy);
    const start = Math.atan2(y0 - cy, x0 - cx);
    let sweep = Math.atan2(y1 - cy, x1 - cx) - start;
    const full = Math.abs(x1 - x0) < 1e-9 && Math.abs(y1 - y0) < 1e-9;
    if (code === 3) {
      if (sweep <= 0 || full) sweep += 2 * Math.PI;
    } else if (sweep >= 0 || full) sweep -= 2 * Math.PI;
    const pieces = Math.min(
      ARC_MAX_PIECES,
      Math.max(1, Math.ceil(Math.abs(sweep) / ARC_MAX_STEP_RAD), Math.ceil((Math.abs(sweep) * radius) / ARC_MAX_CHORD_MM)),
    );
    let px = x0;
    let py = y0;
    let pz = z0;
    for (let k = 1; k <= pieces; k++) {
      const f = k / pieces;
      const angle = start + sweep * f;
      const nx = k === pieces ? x1 : cx + radius * Math.cos(angle);
      const ny = k === pieces ? y1 : cy + radius * Math.sin(angle);
      const nz = z0 + (z1 - z0) * f;
      this.segment(px, py, pz, nx, ny, nz, extruding);
      px = nx;
      py = ny;
      pz = nz;
    }
  }
}

/** Centre of the arc of radius `r` from (x0, y0) to (x1, y1); a negative r takes the long way round. */
export function arcCentreFromRadius(x0, y0, x1, y1, r, clockwise) {
  const dx = x1 - x0;
  const dy = y1 - y0;
  const chord = Math.hypot(dx, dy);
  if (chord === 0 || Math.abs(r) < chord / 2 - 1e-9) return null;
  const h = Math.sqrt(Math.max(0, r * r - (chord * chord) / 4));
  // Left of the chord for a counter-clockwise short arc; flipped for clockwise and for r < 0.
  const side = (clockwise ? -1 : 1) * (r < 0 ? -1 : 1);
  return [x0 + dx / 2 - (side * h * dy) / chord, y0 + dy / 2 + (side * h * dx) / chord];
}

/** Parse a whole text at once (a byte range of layers): the layers it holds. */
export function parseLayers(text, options) {
  const parser = new ToolpathParser(options);
  const layers = parser.feed(text);
  layers.push(...parser.finish());
  return { layers, roles: parser.roles };
}
