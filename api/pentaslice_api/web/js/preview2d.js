// The preview without WebGL: the chosen layer seen from above on a 2D canvas, coloured by role,
// the layer below in light grey for context, travel moves dashed when asked for. Same interface as
// the 3D view (addLayers, show, setModel, fit, resetView, renderNow, dispose).

import { css, roleColour, TRAVEL_CSS } from "./preview-colours.js";

export const kind = "2d";

const MARGIN_PX = 16;

export class ToolpathView {
  constructor(canvas, { roles }) {
    this.canvas = canvas;
    this.context = canvas.getContext("2d");
    this.roles = roles;
    this.layers = new Map();
    this.view = { layer: Infinity, single: true, travel: false, model: false };
    this.bounds = null;
    this.frame = 0;
    this.observer = new ResizeObserver(() => this.render());
    this.observer.observe(canvas.parentElement);
  }

  addLayers(layers) {
    for (const layer of layers) this.layers.set(layer.index, layer);
    this.render();
  }

  show(view) {
    Object.assign(this.view, view);
    this.render();
  }

  setModel() {
    // A top view of one layer has no room for the model; the 3D view shows it.
  }

  fit(bounds) {
    this.bounds = bounds;
    this.render();
  }

  resetView() {
    this.render();
  }

  shownLayer() {
    if (this.layers.has(this.view.layer)) return this.layers.get(this.view.layer);
    let best = null;
    for (const layer of this.layers.values()) if (layer.index <= this.view.layer && (!best || layer.index > best.index)) best = layer;
    return best;
  }

  render() {
    if (this.frame) return;
    this.frame = requestAnimationFrame(() => {
      this.frame = 0;
      this.draw();
    });
  }

  renderNow() {
    if (this.frame) cancelAnimationFrame(this.frame);
    this.frame = 0;
    this.draw();
    return new Promise((resolve) => requestAnimationFrame(() => resolve()));
  }

  draw() {
    const box = this.canvas.parentElement.getBoundingClientRect();
    const ratio = window.devicePixelRatio || 1;
    this.canvas.width = Math.max(1, Math.floor(box.width * ratio));
    this.canvas.height = Math.max(1, Math.floor(box.height * ratio));
    const g = this.context;
    g.setTransform(1, 0, 0, 1, 0, 0);
    g.fillStyle = "#f4f6f8";
    g.fillRect(0, 0, this.canvas.width, this.canvas.height);
    const layer = this.shownLayer();
    if (!layer || !this.bounds) return;
    const [min, max] = this.bounds;
    const width = Math.max(1e-6, max[0] - min[0]);
    const height = Math.max(1e-6, max[1] - min[1]);
    const scale = Math.min((this.canvas.width - 2 * MARGIN_PX * ratio) / width, (this.canvas.height - 2 * MARGIN_PX * ratio) / height);
    const ox = (this.canvas.width - width * scale) / 2 - min[0] * scale;
    const oy = (this.canvas.height + height * scale) / 2 + min[1] * scale;
    // y grows upwards on the bed, downwards on the canvas.
    g.setTransform(scale, 0, 0, -scale, ox, oy);
    g.lineWidth = 1.5 / scale;
    g.lineCap = "round";
    const below = this.layers.get(layer.index - 1);
    if (below) this.stroke(below.extrude, null, () => "#ced4da");
    this.stroke(layer.extrude, layer.roles, (role) => css(roleColour(this.roles()[role])));
    if (this.view.travel) {
      g.setLineDash([3 / scale, 3 / scale]);
      this.stroke(layer.travel, null, () => TRAVEL_CSS);
      g.setLineDash([]);
    }
  }

  stroke(segments, roles, colourOf) {
    const g = this.context;
    let colour = null;
    g.beginPath();
    for (let s = 0; s < segments.length / 6; s++) {
      const next = colourOf(roles ? roles[s] : 0);
      if (next !== colour) {
        if (colour !== null) g.stroke();
        g.beginPath();
        g.strokeStyle = colour = next;
      }
      const o = s * 6;
      g.moveTo(segments[o], segments[o + 1]);
      g.lineTo(segments[o + 3], segments[o + 4]);
    }
    if (colour !== null) g.stroke();
  }

  dispose() {
    if (this.frame) cancelAnimationFrame(this.frame);
    this.observer.disconnect();
  }
}
