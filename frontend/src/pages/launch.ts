// The two forms that start work on a stage: an identification run (the paper's signals or
// presets, the methods, the hysteresis family) and a tracking run (controller type, a model
// per axis, reference, initial offset, placement, axes x / y / xy). Both POST /api/runs and
// open the new run's view; a 422 puts each message next to its field.

import { asApiError, get, post } from "../api";
import { claimFieldErrors, errorBox, h, select, showError } from "../dom";
import { loadPresets, takeDraft } from "../presets";
import { currentStage, knownStages, refreshStages } from "../stagebar";
import type { Listing, Model, Run, SignalSchema, SignalSpec } from "../types";

const PAPER = "paper";
const XT_Y_SHIFT = 79; // the Y axis follows the X reference shifted by 79 samples (XT section 5)
const METHODS = ["sandwich", "hammerstein", "pi", "arx"];
const FAMILIES = ["auto", "nn", "gpi", "bw"];
/**
 * Starting parameters of each controller type, edited as JSON: XT 5.2's sandwich IMC
 * (a_F = 0.355, two-DOF, preview = the model's delay), and for the PIDs the Ziegler–Nichols
 * gains of the simulated xt-stage's sandwich model (as experiments/xt2013-tracking.toml).
 */
const ZN_GAINS = { kp: 0.39209994392850267, ki: 0.12451104591629643, kd: 0.30869222264041035 };
const CONTROLLER_DEFAULTS: Record<string, Record<string, unknown>> = {
  imc: { a_f: 0.355, n: 1, form: "two_dof", preview: "delay", reference: "auto" },
  ff_pid: { ...ZN_GAINS, preview: "delay", reference: "auto" },
  pid: { ...ZN_GAINS },
  compound: {},
};

function field(label: string, input: HTMLElement, hint = ""): HTMLElement {
  return h("label", { class: "field" }, h("span", { class: "name" }, label), input,
    hint ? h("small", { class: "hint" }, hint) : null, h("span", { class: "field-error" }));
}

function axesOf(choice: string): string[] {
  return choice === "xy" ? ["x", "y"] : [choice];
}

async function stageOptions(): Promise<[string, string][]> {
  const stages = knownStages().length ? knownStages() : await refreshStages();
  return stages.map((s) => [s.id, `${s.id}${s.busy ? " (busy)" : ""}`]);
}

/** Presets whose signal type has the given quantity (command or reference). */
function presetOptions(schemas: Record<string, SignalSchema>, quantity: string): [string, string][] {
  return Object.entries(loadPresets())
    .filter(([, spec]) => schemas[spec.type]?.["x-quantity"] === quantity)
    .map(([name, spec]) => [`preset:${name}`, `preset ${name} (${spec.type})`]);
}

async function submit(form: HTMLElement, problem: HTMLElement, body: Record<string, unknown>): Promise<void> {
  showError(problem, null);
  claimFieldErrors(form, []);
  try {
    const run = await post<Run>("/api/runs", body);
    location.hash = `#/runs/${run.id}`;
  } catch (error) {
    const e = asApiError(error);
    showError(problem, e, claimFieldErrors(form, e.fields));
  }
}

export async function renderIdentification(root: HTMLElement): Promise<() => void> {
  const problem = errorBox();
  const schemas = await get<Record<string, SignalSchema>>("/api/signals/schemas");
  const stage = select("stage", await stageOptions(), currentStage());
  stage.dataset.fields = "stage";
  const axes = select("axes", [["x", "x"], ["y", "y"], ["xy", "x and y"]]);
  axes.dataset.fields = "axes";
  const name = h("input", { id: "run-name", type: "text", placeholder: "optional label", "data-fields": "name" });
  const roles = ["degenerate", "sweep", "validation"].map((role) => {
    const picker = select(`signal-${role}`, [[PAPER, "the paper's signal"], ...presetOptions(schemas, "command")]);
    picker.dataset.fields = ["x", "y"].map((axis) => `axes.${axis}.signals.${role}`).join(" ");
    return { role, picker };
  });
  const methods = METHODS.map((method) => ({ method, box: h("input", { type: "checkbox", id: `method-${method}`, checked: true }) }));
  const methodsRow = h("div", { class: "row", "data-fields": "methods" },
    ...methods.map(({ method, box }) => h("label", {}, box, ` ${method}`)));
  const family = select("family", FAMILIES.map((f) => [f, f]));
  family.dataset.fields = "options.family options";
  const form = h("form", { id: "identification-form", class: "panel" },
    field("stage", stage), field("axes", axes), field("name", name),
    h("h3", {}, "Signals (commands)"),
    ...roles.map(({ role, picker }) => field(role, picker)),
    h("h3", {}, "Identification"),
    field("methods", methodsRow), field("hysteresis family (sandwich)", family, "auto: the family with the lowest held-out error"),
    h("button", { type: "submit", id: "launch-identification" }, "Start identification run"));
  root.append(h("h1", {}, "Identification run"),
    h("p", { class: "muted" }, "Plays the degenerated record, the sweep and the validation signal on the stage, records them, identifies the models and scores them on the validation record."),
    problem, form);

  form.addEventListener("submit", (event) => {
    event.preventDefault();
    const presets = loadPresets();
    const signals: Record<string, SignalSpec> = {};
    for (const { role, picker } of roles) {
      if (picker.value.startsWith("preset:")) signals[role] = presets[picker.value.slice(7)];
    }
    void submit(form, problem, {
      kind: "identification", stage: stage.value, name: name.value,
      axes: Object.fromEntries(axesOf(axes.value).map((axis) => [axis, { signals }])),
      methods: methods.filter(({ box }) => box.checked).map(({ method }) => method),
      options: { family: family.value },
    });
  });
  return () => undefined;
}

export async function renderTracking(root: HTMLElement): Promise<() => void> {
  const problem = errorBox();
  const draft = takeDraft();
  const [schemas, modelList] = await Promise.all([
    get<Record<string, SignalSchema>>("/api/signals/schemas"), get<Listing<Model>>("/api/models")]);
  const ready = modelList.data.filter((model) => model.status === "ready");
  const stage = select("stage", await stageOptions(), currentStage());
  stage.dataset.fields = "stage";
  const axes = select("axes", [["x", "x"], ["y", "y"], ["xy", "x and y"]]);
  axes.dataset.fields = "axes";
  const placement = select("placement", [["colocated", "co-located (loop in the stage process)"], ["remote", "remote (one query per sample)"]]);
  placement.dataset.fields = "placement";
  const name = h("input", { id: "run-name", type: "text", placeholder: "optional label", "data-fields": "name" });
  const controllerType = select("controller-type", Object.keys(CONTROLLER_DEFAULTS).map((t) => [t, t]));
  const params = h("textarea", { id: "controller-params", rows: 4, cols: 50, "data-fields": "controller-params" });
  const modelOptions: [string, string][] = [["", "none"], ...ready.map((m): [string, string] =>
    [m.id, `${m.method ?? "?"} · ${m.id.slice(0, 12)}${m.metrics?.fit_pct !== undefined ? ` · fit ${m.metrics.fit_pct.toFixed(1)} %` : ""}`])];
  const modelPickers = ["x", "y"].map((axis) => {
    const sandwich = ready.find((m) => m.method === "sandwich");
    const picker = select(`model-${axis}`, modelOptions, sandwich?.id);
    picker.dataset.fields = `axes.${axis}.controller.model`;
    return { axis, picker };
  });
  const referenceOptions: [string, string][] = [[PAPER, "the paper's reference (XT section 5)"], ...presetOptions(schemas, "reference")];
  const draftReference = draft?.reference as SignalSpec | undefined;
  if (draftReference) referenceOptions.unshift(["draft", `from the signal designer (${draftReference.type})`]);
  const reference = select("reference", referenceOptions);
  reference.dataset.fields = "axes.x.reference axes.y.reference";
  const offset = h("input", { id: "initial-offset", type: "text", value: "3.0", inputmode: "decimal",
    "data-fields": "axes.x.initial_offset_um axes.y.initial_offset_um" });
  params.dataset.fields = "axes.x.controller axes.y.controller";

  const setDefaults = () => { params.value = JSON.stringify(CONTROLLER_DEFAULTS[controllerType.value]); };
  controllerType.addEventListener("change", setDefaults);
  setDefaults();

  const form = h("form", { id: "tracking-form", class: "panel" },
    field("stage", stage), field("axes", axes), field("placement", placement), field("name", name),
    h("h3", {}, "Controller"),
    field("type", controllerType),
    ...modelPickers.map(({ axis, picker }) => field(`model for ${axis}`, picker, axis === "y" ? "used when the axes include y" : "")),
    field("parameters (JSON)", params, "'reference': 'auto' gives the controller the reference for its preview; " +
      "XT's a_f is 0.355 for a sandwich model, 0.517 for a Hammerstein one"),
    h("h3", {}, "Reference"),
    field("reference", reference, "on y, an xt_reference without its own shift is shifted by 79 samples (XT section 5)"),
    field("initial offset (µm)", offset, "pre-position at r(0) − offset before the reference starts"),
    h("button", { type: "submit", id: "launch-tracking" }, "Start tracking run"));
  root.append(h("h1", {}, "Tracking run"), problem, form);

  form.addEventListener("submit", (event) => {
    event.preventDefault();
    let extra: Record<string, unknown>;
    try {
      extra = params.value.trim() ? JSON.parse(params.value) : {};
      if (!extra || typeof extra !== "object" || Array.isArray(extra)) throw new Error("not an object");
    } catch (error) {
      const message = `controller parameters: not a JSON object (${(error as Error).message})`;
      showError(problem, new Error(message));
      return;
    }
    const presets = loadPresets();
    // The Y axis follows XT's reference 79 samples ahead (XT section 5), unless the chosen
    // reference says its own shift: that is what makes the XY trajectory a figure, not a line.
    const referenceFor = (axis: string): SignalSpec => {
      const chosen: SignalSpec = reference.value === "draft" && draftReference ? draftReference
        : reference.value.startsWith("preset:") ? presets[reference.value.slice(7)]
        : { type: "xt_reference", params: {} };
      if (axis === "y" && chosen.type === "xt_reference" && chosen.params.shift === undefined) {
        return { ...chosen, params: { ...chosen.params, shift: XT_Y_SHIFT } };
      }
      return chosen;
    };
    const offsetValue = Number(offset.value);
    const axisSpecs = Object.fromEntries(axesOf(axes.value).map((axis) => {
      const model = modelPickers.find((m) => m.axis === axis)?.picker.value;
      const controller: Record<string, unknown> = { type: controllerType.value, ...extra };
      if (model) controller.model = model;
      return [axis, { controller, reference: referenceFor(axis),
        initial_offset_um: offset.value.trim() && Number.isFinite(offsetValue) ? offsetValue : offset.value }];
    }));
    void submit(form, problem, { kind: "tracking", stage: stage.value, placement: placement.value, name: name.value, axes: axisSpecs });
  });
  return () => undefined;
}
