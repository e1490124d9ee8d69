// Signal designer: a form generated from the signal's schema, a preview that follows the
// typing (debounced), the backend's validation messages next to each field, presets in
// localStorage, and "run on stage": an identification run with this signal, or the
// tracking form with it as the reference.

import { get, post } from "../api";
import { debounce, errorBox, h, num, select, showError } from "../dom";
import { TimePlot } from "../plots/timeplot";
import { deletePreset, loadPresets, savePreset, setDraft } from "../presets";
import { schemaForm, type SchemaForm } from "../schemaform";
import { currentStage } from "../stagebar";
import type { Preview, Run, SignalSchema, SignalSpec } from "../types";

const PREVIEW_DELAY_MS = 250;
/** Roles a command signal can play in an identification run (docs/rest.md). */
const ROLES: [string, string][] = [
  ["degenerate", "step 1: degenerated record"],
  ["sweep", "step 2: sweep"],
  ["validation", "validation record"],
  ["heldout", "held-out record"],
];

export async function renderSignals(root: HTMLElement): Promise<() => void> {
  const schemas = await get<Record<string, SignalSchema>>("/api/signals/schemas");
  const problem = errorBox();
  const typePicker = select("signal-type", Object.keys(schemas).map((t) => [t, t]));
  const fsInput = h("input", { id: "signal-fs", name: "fs", "data-field": "fs", type: "text", inputmode: "decimal", placeholder: "stage rate" });
  const fsError = h("span", { class: "field-error", "data-error-for": "fs" });
  const description = h("p", { class: "muted", id: "signal-description" });
  const formSlot = h("div");
  const info = h("p", { id: "preview-info", class: "muted" });
  const warnings = h("ul", { id: "preview-warnings", class: "warnings" });
  const plotSlot = h("div", { class: "plot-slot" });
  const presetName = h("input", { id: "preset-name", type: "text", placeholder: "preset name" });
  const presetList = h("ul", { id: "presets", class: "presets" });
  const actions = h("div", { class: "actions", id: "run-actions" });
  const actionProblem = errorBox();

  root.append(
    h("h1", {}, "Signal designer"),
    problem,
    h("div", { class: "columns" },
      h("section", { class: "panel" },
        h("label", { class: "field" }, h("span", { class: "name" }, "type"), typePicker),
        description,
        h("label", { class: "field" }, h("span", { class: "name" }, "fs (Hz)"), fsInput,
          h("small", { class: "hint" }, "sample rate; empty: the stage's (30 kHz without one)"), fsError),
        formSlot,
        h("h3", {}, "Presets"),
        h("div", { class: "row" }, presetName, h("button", { id: "save-preset", onclick: () => onSavePreset() }, "Save as preset")),
        presetList),
      h("section", { class: "panel grow" },
        plotSlot, info, warnings,
        h("h3", {}, "Run on stage"),
        actions, actionProblem)));

  let form: SchemaForm;
  let plot: TimePlot | null = null;
  let lastPreview: Preview | null = null;
  let requestNumber = 0;

  const spec = (): SignalSpec => ({ type: typePicker.value, params: form.values() });

  const previewNow = async () => {
    const number = ++requestNumber;
    const body: Record<string, unknown> = { ...spec(), max_points: 4000 };
    const fsText = fsInput.value.trim();
    if (fsText) body.fs = Number.isFinite(Number(fsText)) ? Number(fsText) : fsText;
    const stage = currentStage();
    if (stage) body.stage = stage;
    try {
      const preview = await post<Preview>("/api/signals/preview", body);
      if (number !== requestNumber) return; // a later keystroke's preview is on its way
      lastPreview = preview;
      info.dataset.params = JSON.stringify(body.params); // what the plot shows (tests wait on it)
      form.setErrors([]);
      fsError.textContent = "";
      showError(problem, null);
      drawPreview(preview);
    } catch (error) {
      if (number !== requestNumber) return;
      lastPreview = null;
      const fields = (error as { fields?: { field: string; message: string; limit?: number }[] }).fields ?? [];
      fsError.textContent = fields.filter((f) => f.field === "fs").map((f) => f.message).join("; ");
      const unclaimed = form.setErrors(fields).filter((f) => f.field !== "fs");
      showError(problem, error, unclaimed);
      info.textContent = "preview not updated: fix the fields marked in red";
    }
  };
  const preview = debounce(() => void previewNow(), PREVIEW_DELAY_MS);

  const drawPreview = (p: Preview) => {
    const samples = p.samples;
    const step = p.decimation / p.fs;
    const t = samples.map((_, i) => i * step);
    if (!plot) {
      plot = new TimePlot(plotSlot, { title: "Preview", yLabel: `${p.quantity} (${p.unit})`, series: [{ label: p.type, color: "#1f6feb" }] });
    }
    plot.setData(t, [samples]);
    info.textContent = `${p.n_samples} samples at ${num(p.fs)} Hz = ${num(p.n_samples / p.fs * 1000)} ms · ` +
      `${p.quantity} from ${num(p.min)} to ${num(p.max)} ${p.unit}` +
      (p.decimation > 1 ? ` · shown: every ${p.decimation}th sample` : "");
    info.dataset.samples = String(p.n_samples);
    warnings.replaceChildren(...p.warnings.map((w) => h("li", {}, w)));
  };

  const buildForm = (initial: Record<string, unknown> = {}) => {
    const schema = schemas[typePicker.value];
    description.textContent = `${(schema.description ?? "").replace(/``/g, "")} (${schema["x-quantity"]}, ${schema["x-unit"]})`;
    form = schemaForm(schema, preview, initial);
    formSlot.replaceChildren(form.element);
    plot?.destroy();
    plot = null;
    renderActions(schema);
    void previewNow();
  };

  const renderActions = (schema: SignalSchema) => {
    showError(actionProblem, null);
    if (schema["x-quantity"] === "reference") {
      actions.replaceChildren(
        h("p", { class: "muted" }, "A reference (µm) is what a tracking run follows."),
        h("button", { id: "use-as-reference", onclick: () => {
          setDraft({ reference: spec() });
          location.hash = "#/launch/tracking";
        } }, "Use as tracking reference"));
      return;
    }
    const role = select("signal-role", ROLES, typePicker.value === "swept_sine" ? "sweep"
      : typePicker.value === "xt_validation" ? "validation" : "degenerate");
    const axes = select("signal-axes", [["x", "x"], ["y", "y"], ["xy", "x and y"]]);
    actions.replaceChildren(
      h("p", { class: "muted" }, "Plays this signal in an identification run; the other records take the paper's signals."),
      h("label", { class: "field" }, h("span", { class: "name" }, "as"), role),
      h("label", { class: "field" }, h("span", { class: "name" }, "axes"), axes),
      h("button", { id: "run-identification", onclick: async () => {
        showError(actionProblem, null);
        const stage = currentStage();
        const signals = { [role.value]: spec() };
        const body = { kind: "identification", stage, name: `designer: ${typePicker.value} as ${role.value}`,
          axes: Object.fromEntries(axes.value.split("").map((axis) => [axis, { signals }])) };
        try {
          const run = await post<Run>("/api/runs", body);
          location.hash = `#/runs/${run.id}`;
        } catch (error) {
          showError(actionProblem, error);
        }
      } }, "Run identification on the stage"));
  };

  const renderPresets = () => {
    const presets = loadPresets();
    presetList.replaceChildren(...Object.entries(presets).map(([name, saved]) =>
      h("li", { "data-preset": name },
        h("button", { class: "link", onclick: () => {
          typePicker.value = saved.type;
          buildForm(saved.params);
          presetName.value = name;
        } }, name), ` ${saved.type} `,
        h("button", { class: "small", title: "delete", onclick: () => { deletePreset(name); renderPresets(); } }, "×"))));
    if (!Object.keys(presets).length) presetList.append(h("li", { class: "muted" }, "none saved yet"));
  };

  const onSavePreset = () => {
    const name = presetName.value.trim();
    if (!name) {
      showError(problem, new Error("preset name: give the preset a name"));
      return;
    }
    if (!lastPreview) {
      showError(problem, new Error("preset: the signal is not valid (see the fields in red); fix it before saving"));
      return;
    }
    savePreset(name, spec());
    renderPresets();
  };

  typePicker.addEventListener("change", () => buildForm());
  fsInput.addEventListener("input", preview);
  renderPresets();
  buildForm();
  return () => plot?.destroy();
}
