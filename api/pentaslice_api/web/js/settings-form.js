// The settings form, generated from GET /v1/settings/schema: one fieldset per stage group, the unit
// taken from the option's name (our convention: _mm, _mm_s, _deg, _c, _s, _ratio), the bounds from
// the schema, the everyday options shown and the rest folded under "Advanced". Only values that
// differ from the defaults are sent, as flat "group.option" keys.

import { h } from "./dom.js";

const GROUP_TITLES = {
  load: "Loading",
  orient: "Orientation",
  support: "Supports",
  slice: "Slicing",
  path: "Paths",
  gcode: "G-code",
  fiveaxis: "Five-axis",
};

// Options most jobs change; everything else is "advanced" unless the schema says otherwise (x-advanced).
const EVERYDAY = new Set([
  "load.units",
  "load.scale_ratio",
  "slice.layer_height_mm",
  "slice.first_layer_height_mm",
  "slice.adaptive_layers",
  "path.line_width_mm",
  "path.wall_count",
  "path.top_layers",
  "path.bottom_layers",
  "path.infill_pattern",
  "path.infill_density_ratio",
  "support.mode",
  "support.style",
  "support.overhang_angle_deg",
  "gcode.print_speed_mm_s",
  "gcode.travel_speed_mm_s",
  "gcode.nozzle_temp_c",
  "gcode.bed_temp_c",
  "gcode.fan_ratio",
  "gcode.retract_length_mm",
  "gcode.arc_fitting",
  "fiveaxis.tilt_limit_deg",
  "fiveaxis.overhang_angle_deg",
  "fiveaxis.baseline",
]);

// Longest suffix first: "_mm3_s" before "_s".
const UNITS = [
  ["_g_cm3", "g/cm³", "g_cm3"],
  ["_mm3_s", "mm³/s", "mm3_s"],
  ["_mm_s", "mm/s", "mm_s"],
  ["_deg_s", "°/s", "deg_s"],
  ["_mm2", "mm²", "mm2"],
  ["_mm3", "mm³", "mm3"],
  ["_mm", "mm", "mm"],
  ["_deg", "°", "deg"],
  ["_ratio", "ratio, 0–1", "ratio"],
  ["_c", "°C", "c"],
  ["_s", "s", "s"],
];

export function unitOf(name) {
  for (const [suffix, unit] of UNITS) if (name.endsWith(suffix)) return { suffix, unit };
  return { suffix: "", unit: "" };
}

export function labelOf(name) {
  const { suffix } = unitOf(name);
  const words = name.slice(0, name.length - suffix.length).replaceAll("_", " ");
  return words.charAt(0).toUpperCase() + words.slice(1);
}

function resolve(schema, node) {
  if (node && node.$ref) return schema.$defs[node.$ref.split("/").pop()];
  return node;
}

/** The shape of one option: kind (number, integer, boolean, enum, vector3, object, string), bounds, nullable. */
export function describeOption(prop) {
  const variants = prop.anyOf ? prop.anyOf : [prop];
  const nullable = variants.some((v) => v.type === "null");
  const main = variants.find((v) => v.type !== "null") || {};
  const option = {
    nullable,
    default: prop.default,
    description: prop.description || "",
    min: main.minimum ?? null,
    max: main.maximum ?? null,
    exclusiveMin: main.exclusiveMinimum ?? null,
    exclusiveMax: main.exclusiveMaximum ?? null,
    enum: main.enum || prop.enum || null,
    advanced: prop["x-advanced"],
  };
  if (option.enum) option.kind = "enum";
  else if (main.type === "boolean") option.kind = "boolean";
  else if (main.type === "integer") option.kind = "integer";
  else if (main.type === "number") option.kind = "number";
  else if (main.type === "array" && (main.prefixItems || []).length === 3) option.kind = "vector3";
  else if (main.type === "object") option.kind = "object";
  else option.kind = "string";
  return option;
}

function boundsText(o) {
  const low = o.exclusiveMin !== null ? `more than ${o.exclusiveMin}` : o.min !== null ? `at least ${o.min}` : "";
  const high = o.exclusiveMax !== null ? `less than ${o.exclusiveMax}` : o.max !== null ? `at most ${o.max}` : "";
  return [low, high].filter(Boolean).join(" and ");
}

/** The value of `text` for option `o`, or {error} saying what is wrong; null means "the default (none)". */
export function parseOption(o, raw) {
  const text = typeof raw === "string" ? raw.trim() : raw;
  if (o.kind === "boolean") return { value: Boolean(raw) };
  if (o.kind === "enum") {
    const value = o.enum.find((v) => String(v) === String(text));
    return value === undefined ? { error: `choose one of ${o.enum.join(", ")}` } : { value };
  }
  if (text === "" || text === null) {
    return o.nullable ? { value: null } : { error: "a value is needed" };
  }
  if (o.kind === "number" || o.kind === "integer") {
    const value = Number(text);
    if (!Number.isFinite(value)) return { error: "enter a number" };
    if (o.kind === "integer" && !Number.isInteger(value)) return { error: "enter a whole number" };
    const bad =
      (o.min !== null && value < o.min) ||
      (o.max !== null && value > o.max) ||
      (o.exclusiveMin !== null && value <= o.exclusiveMin) ||
      (o.exclusiveMax !== null && value >= o.exclusiveMax);
    return bad ? { error: `must be ${boundsText(o)}` } : { value };
  }
  if (o.kind === "vector3") {
    const parts = text.split(/[\s,;]+/).filter(Boolean).map(Number);
    if (parts.length !== 3 || !parts.every(Number.isFinite)) return { error: "enter three numbers: x, y, z" };
    return { value: parts };
  }
  if (o.kind === "object") {
    try {
      const value = JSON.parse(text);
      if (!value || typeof value !== "object" || Array.isArray(value)) return { error: 'enter a JSON object, e.g. {"support": 2}' };
      return { value };
    } catch {
      return { error: 'enter a JSON object, e.g. {"support": 2}' };
    }
  }
  return { value: text };
}

function same(a, b) {
  return JSON.stringify(a ?? null) === JSON.stringify(b ?? null);
}

function shownValue(o, value) {
  if (value === null || value === undefined) return "";
  if (o.kind === "vector3") return value.join(", ");
  if (o.kind === "object") return JSON.stringify(value);
  return String(value);
}

function control(id, o, describedBy) {
  const common = { id, name: id, "aria-describedby": describedBy };
  if (o.kind === "boolean") return h("input", { ...common, type: "checkbox", checked: Boolean(o.default) });
  if (o.kind === "enum") {
    return h(
      "select",
      common,
      o.enum.map((v) => h("option", { value: String(v), selected: same(v, o.default) }, String(v))),
    );
  }
  if (o.kind === "number" || o.kind === "integer") {
    const input = h("input", {
      ...common,
      type: "number",
      inputmode: o.kind === "integer" ? "numeric" : "decimal",
      step: o.kind === "integer" ? "1" : "any",
      placeholder: o.default === null ? "automatic" : "",
    });
    if (o.min !== null) input.min = String(o.min);
    if (o.max !== null) input.max = String(o.max);
    input.value = shownValue(o, o.default);
    return input;
  }
  const input = h("input", { ...common, type: "text", spellcheck: "false", placeholder: o.nullable ? "none" : "" });
  input.value = shownValue(o, o.default);
  return input;
}

function field(key, o) {
  const id = `setting-${key.replace(".", "-")}`;
  const { unit } = unitOf(key.split(".")[1]);
  const hintId = `${id}-hint`;
  const errorId = `${id}-error`;
  const input = control(id, o, `${hintId} ${errorId}`);
  const bounds = boundsText(o);
  const hint = [o.description, bounds && `Allowed: ${bounds}.`, `Default: ${shownValue(o, o.default) || "none"}.`]
    .filter(Boolean)
    .join(" ");
  const label = h("label", { for: id }, labelOf(key.split(".")[1]), unit ? h("span", { class: "unit" }, ` (${unit})`) : null);
  const error = h("p", { class: "field-error", id: errorId });
  const row = h(
    "div",
    { class: o.kind === "boolean" ? "setting setting-check" : "setting", dataset: { key } },
    o.kind === "boolean" ? [input, label] : [label, input],
    h("p", { class: "hint", id: hintId }, hint),
    error,
  );
  return { key, option: o, input, error, row };
}

/**
 * Build the form for `schema`; `exclude` lists "group.option" keys another control owns.
 * Returns {element, overrides() -> {values, errors}, showErrors(apiErrors) -> count shown, reset()}.
 */
export function buildSettingsForm(schema, { exclude = [], mode = "planar" } = {}) {
  const skip = new Set(exclude);
  const fields = [];
  const element = h("div", { class: "settings-form" });
  for (const [group, ref] of Object.entries(schema.properties || {})) {
    const def = resolve(schema, ref);
    if (!def || !def.properties) continue;
    const everyday = [];
    const advanced = [];
    for (const [name, prop] of Object.entries(def.properties)) {
      const key = `${group}.${name}`;
      if (skip.has(key)) continue;
      const o = describeOption(prop);
      const f = field(key, o);
      fields.push(f);
      ((o.advanced ?? !EVERYDAY.has(key)) ? advanced : everyday).push(f.row);
    }
    if (!everyday.length && !advanced.length) continue;
    const legend = h("legend", {}, GROUP_TITLES[group] || group);
    const about = def.description ? h("p", { class: "hint group-hint" }, def.description.replaceAll("``", "")) : null;
    const set = h("fieldset", { class: "settings-group", dataset: { group } }, legend, about, everyday);
    if (advanced.length) {
      set.append(h("details", { class: "advanced" }, h("summary", {}, `Advanced ${GROUP_TITLES[group] || group} settings (${advanced.length})`), advanced));
    }
    element.append(set);
  }

  function read(f) {
    const raw = f.option.kind === "boolean" ? f.input.checked : f.input.value;
    return parseOption(f.option, raw);
  }

  function mark(f, message) {
    f.error.textContent = message || "";
    if (message) f.input.setAttribute("aria-invalid", "true");
    else f.input.removeAttribute("aria-invalid");
  }

  for (const f of fields) {
    const check = () => {
      const { error } = read(f);
      mark(f, error);
    };
    f.input.addEventListener("change", check);
    f.input.addEventListener("blur", check);
  }

  const showFiveAxis = (m) => {
    const group = element.querySelector('fieldset[data-group="fiveaxis"]');
    if (group) group.hidden = m !== "five-axis";
  };
  showFiveAxis(mode);

  return {
    element,
    setMode: showFiveAxis,
    /** {values: changed options as flat keys, errors: [{key, message, input}]} */
    overrides() {
      const values = {};
      const errors = [];
      for (const f of fields) {
        const { value, error } = read(f);
        mark(f, error);
        if (error) errors.push({ key: f.key, message: error, input: f.input });
        else if (!same(value, f.option.default)) values[f.key] = value;
      }
      return { values, errors };
    },
    /** Put the API's field problems (field "settings.slice.layer_height_mm") next to their inputs. */
    showErrors(apiErrors) {
      let shown = 0;
      for (const problem of apiErrors || []) {
        const key = String(problem.field || "").replace(/^settings\./, "");
        const f = fields.find((x) => x.key === key);
        if (!f) continue;
        mark(f, problem.message);
        const details = f.row.closest("details");
        if (details) details.open = true;
        if (!shown) f.input.focus();
        shown += 1;
      }
      return shown;
    },
  };
}
