// A finished job's report as people read it: the summary figures, the five-axis components and
// what five-axis saved against 3-axis printing (report["baseline"]), and the warnings.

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
    summary(report),
    orientation(report),
    components(report),
    savings(report),
    warnings(report),
  );
}
