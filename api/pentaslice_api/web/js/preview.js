// The 3D preview (three.js): toolpaths as line segments coloured by role, one pair of buffers
// (extrusions, travel) per loaded layer range, shown up to the chosen layer (or that layer alone)
// by draw ranges, so moving the slider uploads nothing; the model in part coordinates, each
// five-axis component in its colour with an arrow along its build direction.

import { bedGrid, Scene3d, stlMesh, THREE } from "./scene3d.js";
import { componentColour, roleColour } from "./preview-colours.js";
import { componentCentroids } from "./stl.js";

export const kind = "3d";

const TRAVEL_COLOUR = 0x9aa3ad;

function joinLayers(layers, key, colourOf) {
  let total = 0;
  for (const layer of layers) total += layer[key].length;
  const positions = new Float32Array(total);
  const colours = colourOf ? new Float32Array(total) : null;
  const ranges = new Map();
  let offset = 0;
  const colour = new THREE.Color();
  for (const layer of layers) {
    const data = layer[key];
    positions.set(data, offset);
    if (colours) {
      for (let s = 0; s < layer.roles.length; s++) {
        colour.setHex(colourOf(layer.roles[s]));
        const o = offset + s * 6;
        colours[o] = colours[o + 3] = colour.r;
        colours[o + 1] = colours[o + 4] = colour.g;
        colours[o + 2] = colours[o + 5] = colour.b;
      }
    }
    ranges.set(layer.index, [offset / 3, data.length / 3]);
    offset += data.length;
  }
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute("position", new THREE.BufferAttribute(positions, 3));
  if (colours) geometry.setAttribute("color", new THREE.BufferAttribute(colours, 3));
  geometry.computeBoundingSphere();
  return { geometry, ranges };
}

function present(ranges, index, lowest) {
  for (let i = index; i >= lowest; i--) if (ranges.has(i)) return i;
  return null;
}

function drawRange(object, ranges, first, last, view) {
  // Layers of a batch are contiguous in its buffer: [start of `from`, end of `to`] is one range.
  if (view.layer < first || (view.single && view.layer > last)) {
    object.visible = false;
    return;
  }
  const to = present(ranges, Math.min(view.layer, last), first);
  const from = view.single ? (ranges.has(view.layer) ? view.layer : null) : present(ranges, last, first) === null ? null : first;
  if (to === null || from === null) {
    object.visible = false;
    return;
  }
  const start = ranges.has(from) ? ranges.get(from)[0] : 0;
  const [endStart, endCount] = ranges.get(to);
  object.visible = endStart + endCount > start;
  object.geometry.setDrawRange(start, endStart + endCount - start);
}

export class ToolpathView {
  constructor(canvas, { roles }) {
    this.stage = new Scene3d(canvas);
    this.roles = roles;
    this.batches = [];
    this.toolpaths = new THREE.Group();
    this.modelGroup = new THREE.Group();
    this.stage.scene.add(this.toolpaths, this.modelGroup);
    this.extrudeMaterial = new THREE.LineBasicMaterial({ vertexColors: true });
    this.travelMaterial = new THREE.LineBasicMaterial({ color: TRAVEL_COLOUR, transparent: true, opacity: 0.45 });
    this.view = { layer: Infinity, single: false, travel: false, model: true };
    this.grid = null;
  }

  /** Layers of one loaded range (contiguous indices), parsed by gcode-parse.js. */
  addLayers(layers) {
    if (!layers.length) return;
    const sorted = [...layers].sort((a, b) => a.index - b.index);
    const extrude = joinLayers(sorted, "extrude", (role) => roleColour(this.roles()[role]));
    const travel = joinLayers(sorted, "travel", null);
    const batch = {
      first: sorted[0].index,
      last: sorted[sorted.length - 1].index,
      extrude: new THREE.LineSegments(extrude.geometry, this.extrudeMaterial),
      extrudeRanges: extrude.ranges,
      travel: new THREE.LineSegments(travel.geometry, this.travelMaterial),
      travelRanges: travel.ranges,
    };
    batch.extrude.frustumCulled = false;
    batch.travel.frustumCulled = false;
    this.batches.push(batch);
    this.toolpaths.add(batch.extrude, batch.travel);
    this.applyView(batch);
    this.stage.render();
  }

  applyView(batch) {
    drawRange(batch.extrude, batch.extrudeRanges, batch.first, batch.last, this.view);
    drawRange(batch.travel, batch.travelRanges, batch.first, batch.last, this.view);
    if (!this.view.travel) batch.travel.visible = false;
  }

  /** {layer, single, travel, model}: what to show; draws at the next frame. */
  show(view) {
    Object.assign(this.view, view);
    for (const batch of this.batches) this.applyView(batch);
    this.modelGroup.visible = this.view.model;
    this.stage.render();
  }

  /** The model (parseStl output) with the job's components (preview.json) and their build directions. */
  setModel({ positions, attributes, bounds }, components, fiveAxis) {
    const mesh = stlMesh(positions, attributes, (attribute) => (fiveAxis && attribute ? componentColour(attribute - 1) : 0xa7b4c2), { opacity: 0.22 });
    mesh.renderOrder = -1;
    this.modelGroup.add(mesh);
    if (fiveAxis && components.length) {
      const centres = componentCentroids(positions, attributes);
      const size = Math.hypot(bounds[1][0] - bounds[0][0], bounds[1][1] - bounds[0][1], bounds[1][2] - bounds[0][2]);
      for (const component of components) {
        const origin = centres.get(component.index);
        if (!origin || !component.build_direction) continue;
        const direction = new THREE.Vector3(...component.build_direction).normalize();
        const arrow = new THREE.ArrowHelper(direction, new THREE.Vector3(...origin), size * 0.35, componentColour(component.index), size * 0.06, size * 0.03);
        this.modelGroup.add(arrow);
      }
    }
    this.stage.render();
  }

  fit(bounds) {
    if (this.grid) {
      this.stage.scene.remove(this.grid);
      this.grid.geometry.dispose();
      this.grid.material.dispose();
    }
    this.grid = bedGrid(bounds);
    this.stage.scene.add(this.grid);
    this.stage.fit(bounds);
  }

  resetView() {
    this.stage.reset();
  }

  renderNow() {
    return this.stage.renderNow();
  }

  dispose() {
    this.extrudeMaterial.dispose();
    this.travelMaterial.dispose();
    this.stage.dispose();
  }
}
