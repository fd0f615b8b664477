// Where the preview's toolpaths come from. With the job's preview.json (layer byte offsets) the
// G-code is fetched a layer range at a time with Range requests, the ranges nearest the layer the
// person looks at first; without it (jobs from before preview.json) the G-code is streamed once
// and drawn as it arrives. Either way no request holds more than a batch of layers.

import { getJson, request } from "./api.js";
import { KNOWN_ROLES, ToolpathParser, readHeader } from "./gcode-parse.js";

const FIRST_BATCH_BYTES = 64 * 1024; // small, so the first layers are drawn at once
const BATCH_BYTES = 512 * 1024;
const PARALLEL_RANGES = 2; // of the browser's 6 connections per host, leave some for the page
const HEADER_BYTES = 64 * 1024;

/** Build direction in part coordinates of table angles (A, C): t = Rz(-sC*C) Rx(-sA*A) (0, 0, 1). */
export function buildDirection(kinematics, aDeg, cDeg) {
  if (!kinematics || kinematics.kind !== "xyzac-trt") return [0, 0, 1];
  const a = (-kinematics.a_sign * aDeg * Math.PI) / 180;
  const c = (-kinematics.c_sign * cDeg * Math.PI) / 180;
  // Rx(a) (0,0,1) = (0, -sin a, cos a); then Rz(c).
  const y = -Math.sin(a);
  return [-Math.sin(c) * y, Math.cos(c) * y, Math.cos(a)];
}

/** Maps each parser's role indices onto one shared list (parsers may meet new roles in any order). */
class RoleTable {
  constructor(roles) {
    this.names = [...roles];
  }

  adopt(layers, parserRoles) {
    const map = parserRoles.map((name) => {
      let index = this.names.indexOf(name);
      if (index < 0) index = this.names.push(name) - 1;
      return Math.min(index, 255);
    });
    for (const layer of layers) for (let i = 0; i < layer.roles.length; i++) layer.roles[i] = map[layer.roles[i]];
    return layers;
  }
}

function batchesOf(layers) {
  const batches = [];
  let current = null;
  for (const layer of layers) {
    const limit = batches.length === 0 ? FIRST_BATCH_BYTES : BATCH_BYTES;
    if (!current || layer.end - current.start > limit) {
      current = { first: layer.index, last: layer.index, start: layer.start, end: layer.end, state: "pending" };
      batches.push(current);
    } else {
      current.last = layer.index;
      current.end = layer.end;
    }
  }
  return batches;
}

async function rangeText(path, start, end, signal) {
  const response = await request(path, { range: [start, end], signal });
  const buffer = await response.arrayBuffer();
  // A server that ignored Range sent the whole file: cut the part asked for.
  const bytes = response.status === 206 ? new Uint8Array(buffer) : new Uint8Array(buffer, start, end - start);
  return new TextDecoder().decode(bytes);
}

/** Toolpaths of a job with preview.json: layer ranges of the G-code, nearest the focus first. */
class RangedToolpaths {
  constructor(job, index, signal) {
    this.gcodePath = job.artifacts.gcode;
    this.signal = signal;
    this.mode = index.mode;
    this.kinematics = index.kinematics || { kind: "xyz" };
    this.roleTable = new RoleTable(index.roles && index.roles.length ? index.roles : KNOWN_ROLES);
    this.layers = [...index.layers].sort((a, b) => a.index - b.index);
    this.layerCount = this.layers.length;
    this.meta = new Map(this.layers.map((l) => [l.index, { index: l.index, zMm: l.z_mm, heightMm: l.height_mm, component: l.component ?? null, aDeg: l.a_deg ?? 0, cDeg: l.c_deg ?? 0 }]));
    this.components = (index.components || []).map((c) => ({ ...c }));
    this.bounds = index.bounds_mm || null;
    this.batches = batchesOf(this.layers);
    this.focusLayer = 0;
    this.loaded = 0;
  }

  get roles() {
    return this.roleTable.names;
  }

  focus(layer) {
    this.focusLayer = layer;
  }

  nextBatch() {
    let best = null;
    let bestDistance = Infinity;
    for (const b of this.batches) {
      if (b.state !== "pending") continue;
      const distance = this.focusLayer < b.first ? b.first - this.focusLayer : this.focusLayer > b.last ? this.focusLayer - b.last : 0;
      if (distance < bestDistance) {
        best = b;
        bestDistance = distance;
      }
    }
    return best;
  }

  async start({ onLayers, onProgress }) {
    // M82/M83 sit in the preamble just before the first layer: read the header's end.
    const headEnd = this.layers.length ? this.layers[0].start : 0;
    const headStart = Math.max(0, headEnd - HEADER_BYTES);
    const header = readHeader(headEnd > 0 ? await rangeText(this.gcodePath, headStart, headEnd, this.signal) : "");
    const relativeE = header.relativeE ?? true;
    const worker = async () => {
      for (let batch = this.nextBatch(); batch; batch = this.nextBatch()) {
        batch.state = "loading";
        const text = await rangeText(this.gcodePath, batch.start, batch.end, this.signal);
        const first = this.meta.get(batch.first);
        const parser = new ToolpathParser({ relativeE, kinematics: this.kinematics, aDeg: first.aDeg, cDeg: first.cDeg });
        const layers = [...parser.feed(text), ...parser.finish()];
        for (const layer of layers) {
          const meta = this.meta.get(layer.index);
          if (meta) Object.assign(layer, { zMm: meta.zMm, heightMm: meta.heightMm, component: meta.component, aDeg: meta.aDeg, cDeg: meta.cDeg });
        }
        batch.state = "done";
        this.loaded += batch.last - batch.first + 1;
        onLayers(this.roleTable.adopt(layers, parser.roles));
        onProgress(this.loaded, this.layerCount);
      }
    };
    await Promise.all(Array.from({ length: PARALLEL_RANGES }, worker));
  }
}

/** Toolpaths of a job without preview.json: the G-code streamed once, layers drawn as they arrive. */
class StreamedToolpaths {
  constructor(job, signal) {
    this.gcodePath = job.artifacts.gcode;
    this.signal = signal;
    this.mode = job.mode;
    this.kinematics = { kind: "xyz" };
    this.roleTable = new RoleTable(KNOWN_ROLES);
    this.layerCount = job.report && Number.isFinite(job.report.layers) ? job.report.layers : null;
    this.meta = new Map();
    this.components = [];
    this.bounds = null;
    this.loaded = 0;
  }

  get roles() {
    return this.roleTable.names;
  }

  focus() {
    // One pass from the start: there is nothing to reorder.
  }

  noteComponents(layers) {
    for (const layer of layers) {
      this.meta.set(layer.index, { index: layer.index, zMm: layer.zMm, heightMm: layer.heightMm, component: layer.component, aDeg: layer.aDeg, cDeg: layer.cDeg });
      if (layer.component === null || layer.component === undefined) continue;
      let component = this.components.find((c) => c.index === layer.component);
      if (!component) {
        component = {
          index: layer.component,
          parent: null,
          a_deg: layer.aDeg,
          c_deg: layer.cDeg,
          build_direction: buildDirection(this.kinematics, layer.aDeg, layer.cDeg),
          first_layer: layer.index,
          last_layer: layer.index,
        };
        this.components.push(component);
      }
      component.last_layer = layer.index;
    }
  }

  async start({ onLayers, onProgress }) {
    const response = await request(this.gcodePath, { signal: this.signal });
    const reader = response.body.pipeThrough(new TextDecoderStream()).getReader();
    let parser = null;
    let head = "";
    const emit = (layers) => {
      if (!layers.length) return;
      this.roleTable.adopt(layers, parser.roles);
      this.noteComponents(layers);
      this.loaded += layers.length;
      onLayers(layers);
      onProgress(this.loaded, this.layerCount);
    };
    for (;;) {
      const { value, done } = await reader.read();
      if (done) break;
      if (!parser) {
        // The header (kinematics, E mode, layer count) comes before the first layer.
        head += value;
        if (!head.includes(";LAYER:") && head.length < HEADER_BYTES) continue;
        const header = readHeader(head);
        this.kinematics = header.kinematics || this.kinematics;
        this.layerCount = header.layerCount ?? this.layerCount;
        parser = new ToolpathParser({ relativeE: header.relativeE ?? true, kinematics: this.kinematics });
        emit(parser.feed(head));
        continue;
      }
      emit(parser.feed(value));
    }
    if (!parser) {
      const header = readHeader(head);
      parser = new ToolpathParser({ relativeE: header.relativeE ?? true, kinematics: header.kinematics || this.kinematics });
      emit(parser.feed(head));
    }
    emit(parser.finish());
    this.layerCount = this.loaded;
    onProgress(this.loaded, this.layerCount);
  }
}

/** The toolpath source of a succeeded job (its artifacts say whether preview.json exists). */
export async function openToolpaths(job, { signal }) {
  if (job.artifacts["preview.json"]) {
    const index = await getJson(job.artifacts["preview.json"], { signal });
    return new RangedToolpaths(job, index, signal);
  }
  return new StreamedToolpaths(job, signal);
}
