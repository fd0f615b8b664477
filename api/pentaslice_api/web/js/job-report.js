// A finished job's report as people read it: the summary figures, the five-axis components and
// what five-axis saved against 3-axis printing (report["baseline"]), the scores of an orientation
// an automatic preset chose (an orient job's report, also shown on the upload page), and the warnings.

import { h } from "./dom.js";
import { angle, duration, number, percentOf } from "./format.js";

function row(label, value) {
  return [h("dt", {}, label), h("dd", {}, value)];
}

function summary(report) {
  const metres = Number.isFinite(report.filament_mm) ? `${number(report.filament_mm / 1000, 2)} m` : "–";
  const grams = Number.isFinite(report.filament_g) ? `${number(report.filament_g, 1)} g` : "–";
  const items = [
    row("Layers", report.layers ?? "–"),
    row("Print time", duration(report.print_time_s)),
    row("Filament", `${metres}, ${grams}`),
  ];
  if (Number.isFinite(report.support_volume_mm3)) items.push(row("Support volume", `${number(report.support_volume_mm3, 0)} mm³`));
  if (Number.isFinite(report.support_filament_mm)) items.push(row("Support filament", `${number(report.support_filament_mm / 1000, 2)} m`));
  if (Number.isFinite(report.height_mm)) items.push(row("Height", `${number(report.height_mm, 1)} mm`));
  if (Number.isFinite(report.gcode_lines)) items.push(row("G-code lines", number(report.gcode_lines, 0)));
  return h("dl", { class: "figures", id: "report-summary" }, items);
}

function orientation(report) {
  const parts = (report.orientation || []).filter((o) => o && o.direction);
  if (!parts.length) return null;
  return h(
    "ul",
    { class: "orientation-result" },
    parts.map((o) => {
      const how = o.mode === "auto" ? `chosen by the ${o.preset} preset` : "kept from the file";
      const turn = (o.rotation_deg || []).map((v) => number(v, 1)).join(", ");
      return h("li", {}, `${o.name}: build direction (${o.direction.map((v) => number(v, 2)).join(", ")}), ${how}${turn ? `, turned (${turn})°` : ""}.`);
    }),
  );
}

// The objectives the orient stage scores each build direction on (OrientationScore), with units.
const OBJECTIVES = [
  ["support_volume_mm3", "Support volume", (v) => `${number(v, 0)} mm³`],
  ["support_contact_mm2", "Support contact area", (v) => `${number(v, 0)} mm²`],
  ["build_height_mm", "Build height", (v) => `${number(v, 1)} mm`],
  ["build_time_s", "Print time (rough estimate)", duration],
  ["surface_error_mm2", "Stair-stepped surface", (v) => `${number(v, 0)} mm²`],
  ["stability_ratio", "Stability (ratio; 0: centre of mass over the edge of its footprint)", (v) => number(v, 2)],
  ["strength_penalty", "Layers across the load (0 best, 1 worst)", (v) => number(v, 2)],
  ["score", "Preset score (lower is better)", (v) => number(v, 3)],
];

/** An angle in degrees to one decimal, without a "-0.0°" for float noise. */
function degrees(value) {
  const rounded = Math.round(value * 10) / 10;
  return `${(rounded === 0 ? 0 : rounded).toFixed(1)}°`;
}

/** "turned about X, then Y, then Z by (-90.0°, 0.0°, 0.0°)" for a [x, y, z] turn in degrees. */
export function turnText(turn) {
  return `turned about X, then Y, then Z by (${turn.map(degrees).join(", ")})`;
}

/** One part's automatic orientation (a report "orientation" entry): how it was chosen, in a sentence. */
export function chosenText(entry) {
  const turn = entry.rotate_deg || entry.rotation_deg || [0, 0, 0];
  const direction = (entry.direction || []).map((v) => number(v, 2)).join(", ");
  const tried = Number.isFinite(entry.candidates) ? `; the best of ${entry.candidates} directions tried` : "";
  return `${entry.name}: ${turnText(turn)}, build direction (${direction}) by the ${entry.preset} preset${tried}.`;
}

/** The objective scores of the orientation chosen against those of the file's own, or null. */
export function orientationScores(entry) {
  const chosen = entry.chosen;
  if (!chosen) return null;
  const input = entry.input || {};
  const wanted = ([key]) =>
    Number.isFinite(chosen[key]) && (key !== "strength_penalty" || entry.preset === "strongest" || chosen[key] !== 0);
  const show = (format, value) => (Number.isFinite(value) ? format(value) : "–");
  return h(
    "table",
    { class: "orient-scores" },
    h("caption", {}, `Scores of ${entry.name} as chosen and as in the file`),
    h("thead", {}, h("tr", {}, ["Objective", "Chosen", "As in the file"].map((t) => h("th", { scope: "col" }, t)))),
    h(
      "tbody",
      {},
      OBJECTIVES.filter(wanted).map(([key, label, format]) =>
        h("tr", { dataset: { objective: key } }, h("th", { scope: "row" }, label), h("td", {}, show(format, chosen[key])), h("td", {}, show(format, input[key]))),
      ),
    ),
  );
}

/** An orient job's report: per part the orientation chosen and its scores (it has no layers or G-code). */
function orientSummary(report) {
  const parts = (report.orientation || []).filter((o) => o && o.mode === "auto");
  if (!parts.length) return h("p", { id: "report-summary" }, "The parts keep the orientation they were given; no preset chose one.");
  return h(
    "div",
    { id: "report-summary" },
    h("p", {}, "An orientation preview: the model is placed, not sliced."),
    parts.map((o) => [h("p", {}, chosenText(o)), orientationScores(o)]),
  );
}

function components(report) {
  const list = report.components || [];
  if (!list.length) return null;
  const rows = list.map((c) =>
    h(
      "tr",
      {},
      h("td", {}, c.index),
      h("td", {}, c.parent ?? "–"),
      h("td", {}, `(${(c.build_direction || []).map((v) => number(v, 3)).join(", ")})`),
      h("td", {}, angle(c.a_deg)),
      h("td", {}, angle(c.c_deg)),
      h("td", {}, c.layers ?? "–"),
      h("td", {}, Number.isFinite(c.volume_mm3) ? number(c.volume_mm3, 0) : "–"),
      h("td", {}, Number.isFinite(c.residual_overhang_mm2) ? number(c.residual_overhang_mm2, 1) : "–"),
    ),
  );
  const heads = ["Component", "Parent", "Build direction", "A", "C", "Layers", "Volume (mm³)", "Overhang left (mm²)"];
  return h(
    "table",
    { id: "report-components" },
    h("caption", {}, "Components"),
    h("thead", {}, h("tr", {}, heads.map((t) => h("th", { scope: "col" }, t)))),
    h("tbody", {}, rows),
  );
}

function savings(report) {
  const base = report.baseline;
  if (!base || !base.savings) return null;
  const s = base.savings;
  const against = (name, figures, material, time) =>
    figures
      ? h(
          "tr",
          {},
          h("th", { scope: "row" }, name),
          h("td", {}, `${number(figures.filament_mm / 1000, 2)} m, ${number(figures.filament_g, 1)} g`),
          h("td", {}, duration(figures.print_time_s)),
          h("td", {}, percentOf(material)),
          h("td", {}, percentOf(time)),
        )
      : null;
  return h(
    "table",
    { id: "report-savings" },
    h("caption", {}, "Five-axis against 3-axis printing of the same part"),
    h("thead", {}, h("tr", {}, ["3-axis print", "Filament", "Print time", "Five-axis material / 3-axis", "Five-axis time / 3-axis"].map((t) => h("th", { scope: "col" }, t)))),
    h(
      "tbody",
      {},
      against("with supports everywhere", base.with_supports, s.material_vs_supports_ratio, s.time_vs_supports_ratio),
      against("without supports", base.without_supports, s.material_vs_no_supports_ratio, s.time_vs_no_supports_ratio),
    ),
  );
}

function warnings(report) {
  const list = report.warnings || [];
  if (!list.length) return null;
  return h("details", { class: "warnings" }, h("summary", {}, `Warnings (${list.length})`), h("ul", {}, list.map((w) => h("li", {}, String(w)))));
}

/** The report section of a job's page. */
export function reportSection(report) {
  return h(
    "section",
    { class: "report", "aria-labelledby": "report-title" },
    h("h2", { id: "report-title" }, "Report"),
    report.mode === "orient" ? orientSummary(report) : [summary(report), orientation(report)],
    components(report),
    savings(report),
    warnings(report),
  );
}
