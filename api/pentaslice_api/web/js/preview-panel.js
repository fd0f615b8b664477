// The job page's preview: the controls (layer slider, single layer, travel, model, reset), the
// legend, the five-axis table angles of the current layer and the components, and the choice of
// view: three.js where WebGL works, the 2D canvas where it does not.
//
// Performance marks (read by the browser tests): "pentaslice:preview-interactive" once the first
// layer range is drawn and the controls answer.

import { describeError, request } from "./api.js";
import { h } from "./dom.js";
import { angle, number } from "./format.js";
import { componentColour, css, roleColour, TRAVEL_CSS } from "./preview-colours.js";
import { openToolpaths } from "./preview-data.js";
import { parseStl } from "./stl.js";
import { webglAvailable } from "./webgl.js";

export const INTERACTIVE_MARK = "pentaslice:preview-interactive";

async function chooseView() {
  if (webglAvailable()) {
    try {
      return { module: await import("./preview.js"), note: "" };
    } catch (error) {
      return { module: await import("./preview2d.js"), note: `3D view unavailable (${describeError(error)}): showing one layer from above.` };
    }
  }
  return { module: await import("./preview2d.js"), note: "This browser has no WebGL: showing one layer from above." };
}

function unionBounds(layers, bounds) {
  let [min, max] = bounds || [[Infinity, Infinity, Infinity], [-Infinity, -Infinity, -Infinity]];
  min = [...min];
  max = [...max];
  for (const layer of layers) {
    const d = layer.extrude;
    for (let i = 0; i < d.length; i += 3) {
      for (let k = 0; k < 3; k++) {
        if (d[i + k] < min[k]) min[k] = d[i + k];
        if (d[i + k] > max[k]) max[k] = d[i + k];
      }
    }
  }
  return Number.isFinite(min[0]) ? [min, max] : bounds;
}

export async function mountPreview(container, job, { signal }) {
  const slider = h("input", { type: "range", id: "layer-slider", min: "0", max: "0", step: "1", value: "0", disabled: true, "aria-describedby": "layer-readout" });
  const readout = h("output", { id: "layer-readout", for: "layer-slider", "aria-live": "polite" }, "–");
  const single = h("input", { type: "checkbox", id: "single-layer" });
  const travel = h("input", { type: "checkbox", id: "show-travel" });
  const model = h("input", { type: "checkbox", id: "show-model", checked: true, disabled: true });
  const reset = h("button", { type: "button", id: "reset-view" }, "Reset view");
  const status = h("p", { id: "preview-status", role: "status" }, "Loading the toolpaths…");
  const angles = h("p", { id: "table-angles", class: "table-angles", hidden: true });
  const legend = h("ul", { class: "legend", "aria-label": "Colours by role" });
  const components = h("div", { class: "components" });
  const canvas = h("canvas", {
    id: "preview-canvas",
    tabindex: "0",
    "aria-label": "Toolpath preview. Drag to orbit, right-drag or shift-drag to pan, scroll to zoom; arrow keys pan when focused.",
  });
  const stage = h("div", { class: "preview-stage" }, canvas);
  const viewNote = h("p", { class: "hint", id: "view-note" });
  container.append(
    h(
      "div",
      { class: "preview-tools" },
      h("div", { class: "slider" }, h("label", { for: "layer-slider" }, "Layer"), slider, readout),
      h("div", { class: "checks" },
        h("span", { class: "only-3d" }, single, h("label", { for: "single-layer" }, "Single layer")),
        h("span", {}, travel, h("label", { for: "show-travel" }, "Travel moves")),
        h("span", { class: "only-3d" }, model, h("label", { for: "show-model" }, "Model")),
        reset),
    ),
    stage,
    angles,
    viewNote,
    legend,
    status,
    components,
  );

  const [{ module, note }, source] = await Promise.all([chooseView(), openToolpaths(job, { signal })]);
  viewNote.textContent = note;
  if (module.kind === "2d") {
    // The 2D view always shows one layer from above, without the model.
    for (const part of container.querySelectorAll(".only-3d")) part.hidden = true;
    reset.hidden = true;
    single.checked = true;
    model.checked = false;
  }
  const view = new module.ToolpathView(canvas, { roles: () => source.roles });
  // A planar job on a table machine keeps A = C = 0: only five-axis jobs turn the table.
  const fiveAxis = (source.mode || job.mode) === "five-axis";
  let bounds = source.bounds;
  let fitted = false;
  let touched = false;
  let interactive = false;
  let loadedMax = -1;
  const shownRoles = new Set();
  canvas.addEventListener("pointerdown", () => (touched = true));
  canvas.addEventListener("wheel", () => (touched = true), { passive: true });

  const layerCount = () => source.layerCount ?? Math.max(loadedMax + 1, 1);

  function updateSliderRange() {
    const top = Math.max(0, layerCount() - 1);
    const wasTop = Number(slider.value) >= Number(slider.max);
    slider.max = String(top);
    if (wasTop) slider.value = String(top);
  }

  function describeLayer(index) {
    const meta = source.meta.get(index);
    const parts = [`Layer ${index + 1} of ${layerCount()}`];
    if (meta && Number.isFinite(meta.zMm)) parts.push(`z ${number(meta.zMm, 2)} mm`);
    if (index > loadedMax && source.loaded < layerCount()) parts.push("loading…");
    return parts.join(", ");
  }

  function updateAngles(index) {
    const meta = source.meta.get(index);
    if (!fiveAxis || !meta) {
      angles.hidden = true;
      return;
    }
    angles.hidden = false;
    const known = meta.component !== null && meta.component !== undefined;
    const swatch = h("span", { class: "swatch" });
    if (known) swatch.style.background = css(componentColour(meta.component));
    angles.replaceChildren(...(known ? [swatch] : []), `Component ${known ? meta.component : "–"}: table A ${angle(meta.aDeg)}, C ${angle(meta.cDeg)}`);
  }

  function apply() {
    const layer = Number(slider.value);
    readout.textContent = describeLayer(layer);
    slider.setAttribute("aria-valuetext", readout.textContent);
    updateAngles(layer);
    view.show({ layer, single: single.checked, travel: travel.checked, model: model.checked });
    source.focus(layer);
  }

  function updateLegend(layers) {
    const used = new Set();
    for (const layer of layers) for (const role of layer.roles) used.add(role);
    for (const index of [...used].sort((a, b) => a - b)) {
      const role = source.roles[index];
      if (shownRoles.has(role)) continue;
      shownRoles.add(role);
      const swatch = h("span", { class: "swatch" });
      swatch.style.background = css(roleColour(role));
      legend.append(h("li", {}, swatch, role.toLowerCase().replaceAll("-", " ")));
    }
    if (!legend.querySelector('[data-travel]')) {
      const swatch = h("span", { class: "swatch" });
      swatch.style.background = TRAVEL_CSS;
      legend.append(h("li", { dataset: { travel: "1" } }, swatch, "travel"));
    }
  }

  function showComponents() {
    if (!fiveAxis || !source.components.length) return;
    const rows = source.components.map((c) => {
      const swatch = h("span", { class: "swatch" });
      swatch.style.background = css(componentColour(c.index));
      const dir = (c.build_direction || []).map((v) => number(v, 3)).join(", ");
      return h("tr", {}, h("td", {}, swatch, ` ${c.index}`), h("td", {}, c.parent ?? "–"), h("td", {}, `(${dir})`), h("td", {}, angle(c.a_deg)), h("td", {}, angle(c.c_deg)), h("td", {}, `${(c.first_layer ?? 0) + 1}–${(c.last_layer ?? 0) + 1}`));
    });
    components.replaceChildren(
      h("table", {},
        h("caption", {}, "Five-axis components"),
        h("thead", {}, h("tr", {}, ["Component", "Parent", "Build direction", "A", "C", "Layers"].map((t) => h("th", { scope: "col" }, t)))),
        h("tbody", {}, rows)),
    );
  }

  for (const input of [slider, single, travel, model]) input.addEventListener("input", apply);
  reset.addEventListener("click", () => view.resetView());
  if (bounds) {
    view.fit(bounds);
    fitted = true;
  }
  updateSliderRange();
  slider.value = slider.max;
  showComponents();

  async function onLayers(layers) {
    if (signal.aborted) return;
    for (const layer of layers) loadedMax = Math.max(loadedMax, layer.index);
    if (!source.bounds && !touched) {
      // Without preview.json the extent grows as layers arrive: keep the whole part in view.
      bounds = unionBounds(layers, bounds);
      if (bounds) view.fit(bounds);
      fitted = Boolean(bounds);
    }
    updateSliderRange();
    view.addLayers(layers);
    updateLegend(layers);
    apply();
    if (!interactive && fitted) {
      interactive = true;
      slider.disabled = false;
      await view.renderNow();
      performance.mark(INTERACTIVE_MARK);
      container.dataset.interactive = "true";
      loadModel();
    }
  }

  function onProgress(loaded, total) {
    if (total && loaded >= total) status.textContent = `All ${total} layers loaded.`;
    else status.textContent = `Loading the toolpaths: ${loaded} of ${total ?? "?"} layers.`;
    if (total && loaded >= total) {
      container.dataset.loaded = "true";
      showComponents();
      apply();
    }
  }

  async function loadModel() {
    const path = job.artifacts["model.stl"];
    if (!path) {
      model.title = "This job has no model.stl artifact";
      return;
    }
    try {
      const response = await request(path, { signal });
      const parsed = parseStl(await response.arrayBuffer());
      if (signal.aborted) return;
      view.setModel(parsed, source.components, fiveAxis);
      model.disabled = false;
      apply();
    } catch (error) {
      if (error.name !== "AbortError") viewNote.textContent = `The model could not be shown: ${describeError(error)}`;
    }
  }

  source
    .start({ onLayers, onProgress })
    .catch((error) => {
      if (error.name === "AbortError" || signal.aborted) return;
      status.textContent = `The toolpaths could not be loaded: ${describeError(error)}`;
      status.classList.add("problem");
    });

  return () => view.dispose();
}
