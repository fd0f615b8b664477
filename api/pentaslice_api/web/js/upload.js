// The upload page: a file (dropped or picked), the printer profile, the mode, the orientation
// preset with a look at the part as it will be turned (for an automatic preset, the server's choice
// previewed by an orient job, which Slice then prints exactly), and the generated settings form.

import { describeError, getJson, uploadForm } from "./api.js";
import { clear, errorBox, h, progressBar } from "./dom.js";
import { bytes } from "./format.js";
import { chosenText, orientationScores } from "./job-report.js";
import { OrientJobError, previewOrientation } from "./orient-preview.js";
import { buildSettingsForm, parseOption } from "./settings-form.js";
import { parseStl, rotateXYZ } from "./stl.js";
import { webglAvailable } from "./webgl.js";

const ACCEPT = ".stl,.obj,.ply,.3mf,.xyz,.pts,.txt,.csv,.pcd";
const PREVIEW_MAX_BYTES = 64 * 1024 * 1024;
const ORIENT_KEYS = ["orient.mode", "orient.preset", "orient.rotate_deg"];
const ORIENT_CHOICES = [
  { value: "min-support", label: "Automatic: least support (default)" },
  { value: "fastest", label: "Automatic: fastest print" },
  { value: "best-surface", label: "Automatic: best surface" },
  { value: "strongest", label: "Automatic: strongest layers" },
  { value: "none", label: "Keep the file's orientation" },
  { value: "rotate", label: "Turn by hand" },
];

// What the orient stage reads besides the preset (pipeline._orient and the loader): a change to one
// of these may change the direction the preset chooses, so it makes a preview out of date.
const CHOICE_INPUTS = /^(load\.|orient\.|slice\.layer_height_mm$|slice\.first_layer_height_mm$|support\.mode$|support\.overhang_angle_deg$)/;

function orientationSettings(choice, rotation) {
  if (choice === "none") return { "orient.mode": "none" };
  if (choice === "rotate") return { "orient.mode": "none", "orient.rotate_deg": rotation };
  return choice === "min-support" ? {} : { "orient.preset": choice };
}

const automatic = (choice) => choice !== "none" && choice !== "rotate";

export async function mountUpload(main, _params, { signal }) {
  main.append(h("h1", {}, "Upload a model"));
  const loading = h("p", { role: "status" }, "Loading printer profiles and settings…");
  main.append(loading);
  const [profiles, schema] = await Promise.all([
    getJson("/v1/profiles", { signal }),
    getJson("/v1/settings/schema", { signal }),
  ]);
  loading.remove();

  let file = null;
  let orientView = null;
  let previewed = null; // {key, report} of the orient job whose choice Slice prints
  let previewRun = null; // AbortController of the orientation preview under way

  // -- file -----------------------------------------------------------------------------------
  const fileInput = h("input", { id: "file-input", name: "file", type: "file", accept: ACCEPT, "aria-describedby": "file-hint file-error" });
  const chosen = h("p", { id: "file-chosen", "aria-live": "polite" }, "No file chosen yet.");
  const fileError = h("p", { id: "file-error", class: "field-error" });
  const drop = h(
    "div",
    { class: "drop-zone" },
    h("label", { for: "file-input", class: "drop-label" }, "Model file"),
    fileInput,
    h("p", { id: "file-hint", class: "hint" }, "Drop a file here or choose one: a mesh (STL, OBJ, PLY, 3MF) or a point cloud (PLY, XYZ, PTS, TXT, CSV, PCD)."),
    chosen,
    fileError,
  );
  const setFile = (picked) => {
    file = picked;
    fileError.textContent = "";
    fileInput.removeAttribute("aria-invalid");
    chosen.textContent = picked ? `${picked.name}, ${bytes(picked.size)}` : "No file chosen yet.";
    dropPreview(null);
    updateOrientPreview();
  };
  fileInput.addEventListener("change", () => setFile(fileInput.files[0] || null));
  for (const type of ["dragenter", "dragover"]) {
    drop.addEventListener(type, (event) => {
      event.preventDefault();
      drop.classList.add("dragging");
    });
  }
  drop.addEventListener("dragleave", () => drop.classList.remove("dragging"));
  drop.addEventListener("drop", (event) => {
    event.preventDefault();
    drop.classList.remove("dragging");
    const dropped = event.dataTransfer && event.dataTransfer.files[0];
    if (dropped) setFile(dropped);
  });

  // -- printer and mode -----------------------------------------------------------------------
  const printer = h(
    "select",
    { id: "printer", name: "printer", "aria-describedby": "printer-hint printer-error" },
    profiles.map((p) => h("option", { value: p.name }, `${p.name} (${p.kinematics}, ${p.bed_x_mm} × ${p.bed_y_mm} × ${p.height_mm} mm)`)),
  );
  // The API's default printer when it is offered, else the first 3-axis one: planar is the default mode.
  const planarDefault = profiles.find((p) => p.name === "generic-3axis") || profiles.find((p) => p.kinematics === "xyz");
  if (planarDefault) printer.value = planarDefault.name;
  const printerHint = h("p", { id: "printer-hint", class: "hint" });
  const printerError = h("p", { id: "printer-error", class: "field-error" });
  const describePrinter = () => {
    const p = profiles.find((x) => x.name === printer.value);
    printerHint.textContent = p ? `${p.description.split(". ")[0]}. Nozzle ${p.nozzle_diameter_mm} mm.` : "";
  };
  const modeRadios = ["planar", "five-axis"].map((value) =>
    h("input", { type: "radio", name: "mode", id: `mode-${value}`, value, checked: value === "planar" }),
  );
  const mode = () => modeRadios.find((r) => r.checked).value;
  const modeHint = h("p", { class: "hint", id: "mode-hint" });
  const onMode = () => {
    const wantsTable = mode() === "five-axis";
    const current = profiles.find((p) => p.name === printer.value);
    if (wantsTable && current && current.kinematics !== "xyzac-trt") {
      const table = profiles.find((p) => p.kinematics === "xyzac-trt");
      if (table) printer.value = table.name;
    }
    modeHint.textContent = wantsTable
      ? "Five-axis: the part is cut into components that each print upright on a tilting, turning table; no supports."
      : "Planar: flat layers on a 3-axis printer, with generated supports.";
    describePrinter();
    settings.setMode(mode());
    orientSet.hidden = wantsTable;
    if (dropPreview(null)) updateOrientPreview();
  };
  printer.addEventListener("change", () => {
    printerError.textContent = "";
    describePrinter();
  });

  // -- orientation ----------------------------------------------------------------------------
  const orientChoice = h(
    "select",
    { id: "orient-choice", name: "orientation", "aria-describedby": "orient-hint" },
    ORIENT_CHOICES.map((c) => h("option", { value: c.value }, c.label)),
  );
  const rotateInput = h("input", { id: "orient-rotate", type: "text", value: "0, 0, 0", spellcheck: "false", "aria-describedby": "orient-rotate-error" });
  const rotateError = h("p", { id: "orient-rotate-error", class: "field-error" });
  const rotateRow = h("div", { class: "setting", hidden: true }, h("label", { for: "orient-rotate" }, "Turn about X, then Y, then Z (°)"), rotateInput, rotateError);
  const orientHint = h("p", { id: "orient-hint", class: "hint" });
  const orientCanvas = h("canvas", { class: "orient-canvas", tabindex: "0", "aria-label": "The part as it will be placed: drag to turn the view, wheel to zoom" });
  const orientStage = h("div", { class: "orient-stage", hidden: true }, orientCanvas);
  const orientNote = h("p", { class: "hint", id: "orient-note", "aria-live": "polite" });
  const previewButton = h("button", { type: "button", id: "orient-preview-button", "aria-describedby": "orient-preview-status" }, "Preview orientation");
  const previewBar = progressBar("Orientation preview progress", 0);
  previewBar.hidden = true;
  const previewStatus = h("p", { id: "orient-preview-status", class: "hint", role: "status" });
  const previewRow = h("div", { class: "actions" }, previewButton, previewBar, previewStatus);
  const previewResult = h("div", { id: "orient-result" });
  const previewProblem = h("div", { id: "orient-problem" });
  const orientSet = h(
    "fieldset",
    { class: "orientation" },
    h("legend", {}, "Orientation"),
    h("div", { class: "setting" }, h("label", { for: "orient-choice" }, "Build direction"), orientChoice, orientHint),
    rotateRow,
    previewRow,
    previewProblem,
    orientStage,
    orientNote,
    previewResult,
  );
  const rotation = () => parseOption({ kind: "vector3", nullable: false }, rotateInput.value);
  const onOrient = () => {
    const choice = orientChoice.value;
    rotateRow.hidden = choice !== "rotate";
    previewRow.hidden = !automatic(choice);
    orientHint.textContent = automatic(choice)
      ? "Slicing tries 162 directions and keeps the best for this goal. Preview orientation makes that choice on the server and shows it with its scores; Slice then prints exactly that orientation."
      : "The part is printed the way it is turned below.";
    dropPreview(null);
    updateOrientPreview();
  };
  orientChoice.addEventListener("change", onOrient);
  rotateInput.addEventListener("input", () => {
    const { error } = rotation();
    rotateError.textContent = error || "";
    if (!error) updateOrientPreview();
  });

  let previewToken = 0;
  async function updateOrientPreview() {
    const mine = ++previewToken;
    if (!file) {
      orientStage.hidden = true;
      orientNote.textContent = "";
      return;
    }
    if (!/\.stl$/i.test(file.name)) {
      orientStage.hidden = true;
      orientNote.textContent = "The orientation preview shows STL files; other formats are shown on the job page after slicing.";
      return;
    }
    if (file.size > PREVIEW_MAX_BYTES) {
      orientStage.hidden = true;
      orientNote.textContent = `This file is too large to preview here (${bytes(file.size)}); it is shown on the job page after slicing.`;
      return;
    }
    let parsed;
    try {
      parsed = parseStl(await file.arrayBuffer());
    } catch (error) {
      orientStage.hidden = true;
      orientNote.textContent = `No preview: ${describeError(error)}. The API will say whether it can read the file.`;
      return;
    }
    if (mine !== previewToken || signal.aborted) return;
    const choice = orientChoice.value;
    const turn = choice === "rotate" ? rotation().value || [0, 0, 0] : [0, 0, 0];
    rotateXYZ(parsed.positions, turn);
    await showParsed(mine, parsed, choice);
  }

  /** Put `parsed` in the 3D view unless a newer look (token `mine`) was asked for meanwhile. */
  async function showParsed(mine, parsed, choice) {
    const { view, note } = await showOrientation(orientView, orientCanvas, parsed, choice);
    if (mine !== previewToken || signal.aborted) {
      if (view && view !== orientView) view.dispose();
      return;
    }
    orientView = view;
    orientStage.hidden = !view;
    orientNote.textContent = note;
  }

  // -- the orientation preview (an orient job) ------------------------------------------------
  /** The inputs a preview depends on: the file, the mode, the preset and the settings the choice reads. */
  function previewKey(values) {
    const read = Object.entries(values).filter(([key]) => CHOICE_INPUTS.test(key));
    const picked = file && [file.name, file.size, file.lastModified];
    return JSON.stringify({ picked, mode: mode(), choice: orientChoice.value, read });
  }

  /** Forget the preview (and stop one under way); `reason` is said when one was shown. True if one was. */
  function dropPreview(reason) {
    if (previewRun) previewRun.abort();
    previewRun = null;
    const had = previewed !== null;
    previewed = null;
    clear(previewResult);
    clear(previewProblem);
    previewBar.hidden = true;
    previewButton.disabled = false;
    previewStatus.textContent = had && reason ? reason : "";
    return had;
  }

  async function runPreview() {
    clear(problemBox);
    if (!file) {
      noFile();
      return;
    }
    const checked = checkedSettings();
    if (!checked) return;
    dropPreview(null);
    const run = new AbortController();
    previewRun = run;
    const leave = () => run.abort();
    signal.addEventListener("abort", leave, { once: true });
    const key = previewKey(checked);
    const choice = orientChoice.value;
    previewButton.disabled = true;
    previewBar.hidden = false;
    previewBar.update(0);
    previewStatus.textContent = "Sending the file for the preview…";
    try {
      const got = await previewOrientation({
        file,
        printer: printer.value,
        settings: { ...checked, ...orientationSettings(choice) },
        signal: run.signal,
        maxBytes: PREVIEW_MAX_BYTES,
        onUpload: (sent, total) => previewBar.update(total ? sent / total : null),
        onEvent: (data) => {
          previewBar.update(data.progress ?? null);
          previewStatus.textContent = data.stage ? `Choosing the orientation: stage ${data.stage}…` : "Waiting for a worker…";
        },
      });
      if (run.signal.aborted) return;
      previewed = { key, report: got.report };
      showPreview(got);
    } catch (error) {
      if (error.name === "AbortError" || run.signal.aborted) return;
      showPreviewError(error);
    } finally {
      signal.removeEventListener("abort", leave);
      if (previewRun === run) {
        previewRun = null;
        previewButton.disabled = false;
        previewBar.hidden = true;
      }
    }
  }
  previewButton.addEventListener("click", runPreview);

  function showPreview({ report, model }) {
    const chosenParts = (report.orientation || []).filter((o) => o.mode === "auto");
    previewStatus.textContent = "";
    clear(previewResult);
    previewResult.append(
      h("h3", { id: "orient-result-title" }, "The orientation the preset chose"),
      h("ul", { id: "orient-chosen" }, chosenParts.map((o) => h("li", {}, chosenText(o)))),
      ...chosenParts.map((o) => orientationScores(o)).filter(Boolean),
      h(
        "p",
        { class: "hint", id: "orient-slice-note" },
        report.rotate_deg
          ? "Slice prints exactly this orientation (it sends the turn as orient.rotate_deg)."
          : "The parts were turned differently and one setting turns all of them alike, so Slice lets the preset choose again (the same choice).",
      ),
    );
    const mine = ++previewToken;
    if (model) showParsed(mine, model, "previewed");
    else {
      orientStage.hidden = true;
      orientNote.textContent = "The placed model is too large to show here; the scores above are the chosen orientation's.";
    }
  }

  function showPreviewError(error) {
    previewStatus.textContent = "";
    if (!(error instanceof OrientJobError)) {
      showUploadError(error, previewProblem, "The orientation preview was refused");
      return;
    }
    const failure = error.job.error;
    const where = failure && failure.stage ? ` in stage ${failure.stage}` : "";
    const kind = failure ? ` (${failure.kind} error)` : "";
    const box = h("div", { class: "problem", role: "alert", tabindex: "-1", id: "orient-problem-box" },
      h("p", { class: "problem-title" }, `The orientation could not be previewed: the job ${error.job.status}${where}${kind}`),
      h("p", { class: "problem-detail" }, error.message));
    previewProblem.replaceChildren(box);
    if (failure && (failure.kind === "input" || failure.kind === "mesh")) {
      fileError.textContent = failure.reason;
      fileInput.setAttribute("aria-invalid", "true");
    }
    box.focus();
  }

  // -- settings -------------------------------------------------------------------------------
  const settings = buildSettingsForm(schema, { exclude: ORIENT_KEYS });
  const problemBox = h("div", { id: "upload-problem" });
  const submit = h("button", { type: "submit", class: "primary", id: "slice-button" }, "Slice");
  const sending = progressBar("Upload progress", 0);
  sending.hidden = true;

  const form = h(
    "form",
    { id: "upload-form", novalidate: true, "aria-labelledby": "upload-title" },
    h("h2", { id: "upload-title", class: "visually-hidden" }, "Model, printer and settings"),
    drop,
    h("div", { class: "setting" }, h("label", { for: "printer" }, "Printer profile"), printer, printerHint, printerError),
    h("fieldset", { class: "mode" }, h("legend", {}, "Mode"),
      h("div", { class: "radio" }, modeRadios[0], h("label", { for: "mode-planar" }, "Planar (3-axis, with supports)")),
      h("div", { class: "radio" }, modeRadios[1], h("label", { for: "mode-five-axis" }, "Five-axis (support-free, tilting and turning table)")),
      modeHint),
    orientSet,
    h("section", { class: "settings", "aria-labelledby": "settings-title" }, h("h2", { id: "settings-title" }, "Settings"),
      h("p", { class: "hint" }, "Only the values you change are sent; the rest keep their defaults."), settings.element),
    problemBox,
    h("div", { class: "actions" }, submit, sending),
  );
  for (const radio of modeRadios) radio.addEventListener("change", onMode);
  // A setting the choice reads changed after a preview: the preset might now choose otherwise.
  form.addEventListener("change", (event) => {
    if (!previewed || event.target === fileInput || event.target === orientChoice) return;
    if (previewKey(settings.overrides().values) === previewed.key) return;
    dropPreview("The settings the choice depends on changed: preview again to see the preset's new choice.");
    updateOrientPreview();
  });
  main.append(form);
  onMode();
  onOrient();

  function noFile() {
    fileError.textContent = "Choose a model file first.";
    fileInput.setAttribute("aria-invalid", "true");
    fileInput.focus();
  }

  /** The changed settings, or null after pointing at the first one that is wrong. */
  function checkedSettings() {
    const { values, errors } = settings.overrides();
    const turn = rotation();
    if (orientChoice.value === "rotate" && turn.error) errors.unshift({ message: turn.error, input: rotateInput });
    if (!errors.length) return values;
    const details = errors[0].input.closest("details");
    if (details) details.open = true;
    errors[0].input.focus();
    problemBox.append(h("p", { class: "problem", role: "alert" }, `Fix ${errors.length} setting${errors.length > 1 ? "s" : ""} first: ${errors[0].key || "rotation"} ${errors[0].message}.`));
    return null;
  }

  /** How Slice turns the part: exactly as previewed when the preview is still current, else the choice made here. */
  function sliceOrientation(values) {
    if (previewed && previewed.report.rotate_deg && previewed.key === previewKey(values)) {
      return { "orient.mode": "none", "orient.rotate_deg": previewed.report.rotate_deg };
    }
    return orientationSettings(orientChoice.value, rotation().value);
  }

  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    clear(problemBox);
    printerError.textContent = "";
    if (!file) {
      noFile();
      return;
    }
    const values = checkedSettings();
    if (!values) return;
    const overrides = mode() === "five-axis" ? values : { ...values, ...sliceOrientation(values) };
    const body = new FormData();
    body.append("printer", printer.value);
    body.append("mode", mode());
    body.append("settings", JSON.stringify(overrides));
    body.append("file", file, file.name);
    submit.disabled = true;
    sending.hidden = false;
    sending.update(0);
    try {
      const job = await uploadForm("/v1/jobs", body, { signal, onProgress: (sent, total) => sending.update(total ? sent / total : null) });
      location.hash = `#/jobs/${job.id}`;
    } catch (error) {
      if (error.name === "AbortError") return;
      submit.disabled = false;
      sending.hidden = true;
      showUploadError(error);
    }
  });

  function showUploadError(error, box = problemBox, refused = "The upload was refused") {
    box.append(errorBox(error, { heading: error.status ? `${refused}: ${error.title}` : undefined }));
    const fields = error.errors || [];
    settings.showErrors(fields);
    for (const problem of fields) {
      if (problem.field === "file") {
        fileError.textContent = problem.message;
        fileInput.setAttribute("aria-invalid", "true");
      }
      if (problem.field === "printer") printerError.textContent = problem.message;
    }
    if (!fields.length && error.status >= 400 && /file|format|mesh|STL|empty/i.test(error.detail)) {
      fileError.textContent = error.detail;
    }
    box.querySelector(".problem").focus?.();
  }

  return () => {
    previewToken++;
    if (previewRun) previewRun.abort();
    if (orientView) orientView.dispose();
  };
}

async function showOrientation(existing, canvas, parsed, choice) {
  if (!webglAvailable()) return { view: null, note: "No 3D preview: this browser has no WebGL." };
  let module;
  try {
    module = await import("./orient-view.js");
  } catch (error) {
    return { view: null, note: `No 3D preview: ${describeError(error)}` };
  }
  const view = existing || new module.OrientView(canvas);
  view.show(parsed);
  let note = "Shown as it will be placed on the bed.";
  if (choice === "previewed") note = "Shown as the preset turns it and places it on the bed: the orientation Slice prints.";
  else if (automatic(choice)) note = "Shown as in the file; slicing turns it to the direction the preset scores best (Preview orientation shows it).";
  return { view, note };
}
