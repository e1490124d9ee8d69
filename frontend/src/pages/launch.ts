// The two forms that start work on a stage: an identification run (the paper's signals or
// presets, the methods, the hysteresis family) and a tracking run (controller type, a model
// per axis, reference, initial offset, placement, the stage's axes). Both offer only what the
// chosen stage supports (its axes and controllers; the methods, families and controller
// defaults of the backend's registry; per axis the models identified on that stage and axis
// that the controller can use), check the spec with the backend while it is edited (the
// submit button stays off while it is a 422, whose messages sit next to their fields), then
// POST /api/runs and open the new run's view.

import { asApiError, post } from "../api";
import { claimFieldErrors, errorBox, h, select, showError } from "../dom";
import { liveCheck } from "../formcheck";
import { modelOptions, origin } from "../modelchoice";
import { loadPresets, takeDraft } from "../presets";
import { loadRegistry } from "../registry";
import { currentStage, knownStages, refreshStages } from "../stagebar";
import { get } from "../api";
import type { Listing, Model, Registry, RunAccepted, SignalSchema, SignalSpec, Stage } from "../types";

const PAPER = "paper";
const XT_Y_SHIFT = 79; // the Y axis follows the X reference shifted by 79 samples (XT section 5)

function field(label: string, input: HTMLElement, hint = ""): HTMLElement {
  return h("label", { class: "field" }, h("span", { class: "name" }, label), input,
    hint ? h("small", { class: "hint" }, hint) : null, h("span", { class: "field-error" }));
}

async function loadStages(): Promise<Stage[]> {
  return knownStages().length ? knownStages() : await refreshStages();
}

function stagePicker(stages: Stage[]): HTMLSelectElement {
  const picker = select("stage", stages.map((s) => [s.id, `${s.id}${s.plant ? ` (${s.plant})` : ""}${s.busy ? " busy" : ""}`]),
    currentStage());
  picker.dataset.fields = "stage";
  return picker;
}

/** The axis choices of a stage: each axis alone, and all of them together ("xy" for x and y). */
function axisChoices(stage: Stage | undefined): [string, string][] {
  const names = (stage?.axes ?? []).map((a) => a.name);
  const choices: [string, string][] = names.map((name) => [name, name]);
  if (names.length > 1) choices.push([names.join(""), names.join(" and ")]);
  return choices;
}

function axesOf(stage: Stage | undefined, choice: string): string[] {
  const names = (stage?.axes ?? []).map((a) => a.name);
  return names.includes(choice) ? [choice] : names.filter((name) => choice.includes(name));
}

function fillSelect(picker: HTMLSelectElement, options: [string, string][], keep = true): void {
  const previous = picker.value;
  picker.replaceChildren(...options.map(([value, label]) => h("option", { value }, label)));
  if (keep && options.some(([value]) => value === previous)) picker.value = previous;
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
    const run = await post<RunAccepted>("/api/runs", body);
    location.hash = `#/runs/${run.id}`;
  } catch (error) {
    const e = asApiError(error);
    showError(problem, e, claimFieldErrors(form, e.fields));
  }
}

export async function renderIdentification(root: HTMLElement): Promise<() => void> {
  const problem = errorBox();
  const [schemas, registry, stages] = await Promise.all([
    get<Record<string, SignalSchema>>("/api/signals/schemas"), loadRegistry(), loadStages()]);
  const stage = stagePicker(stages);
  const axes = h("select", { id: "axes", name: "axes", "data-fields": "axes" });
  const name = h("input", { id: "run-name", type: "text", placeholder: "optional label", "data-fields": "name" });
  const roles = ["degenerate", "sweep", "validation"].map((role) => {
    const picker = select(`signal-${role}`, [[PAPER, "the paper's signal"], ...presetOptions(schemas, "command")]);
    return { role, picker };
  });
  const methods = registry.methods.map(({ name: method, default: ticked }) =>
    ({ method, box: h("input", { type: "checkbox", id: `method-${method}`, checked: ticked }) }));
  const methodsRow = h("div", { class: "row", "data-fields": "methods" },
    ...methods.map(({ method, box }) => h("label", {}, box, ` ${method}`)));
  const family = select("family", registry.families.map((f) => [f, f]));
  family.dataset.fields = "options.family options";
  const button = h("button", { type: "submit", id: "launch-identification" }, "Start identification run");
  const form = h("form", { id: "identification-form", class: "panel" },
    field("stage", stage), field("axes", axes), field("name", name),
    h("h3", {}, "Signals (commands)"),
    ...roles.map(({ role, picker }) => field(role, picker)),
    h("h3", {}, "Identification"),
    field("methods", methodsRow, "second_order: CC eq. 3's linear part, the model a compound controller needs"),
    field("hysteresis family (sandwich)", family, "auto: the family with the lowest held-out error"),
    button);
  root.append(h("h1", {}, "Identification run"),
    h("p", { class: "muted" }, "Plays the degenerated record, the sweep and the validation signal on the stage, records them, identifies the models and scores them on the validation record."),
    problem, form);

  const chosenStage = () => stages.find((s) => s.id === stage.value);
  const showAxes = () => fillSelect(axes, axisChoices(chosenStage()));
  const spec = () => {
    const presets = loadPresets();
    const signals: Record<string, SignalSpec> = {};
    for (const { role, picker } of roles) {
      if (picker.value.startsWith("preset:")) signals[role] = presets[picker.value.slice(7)];
    }
    const axisNames = axesOf(chosenStage(), axes.value);
    for (const { role, picker } of roles) picker.dataset.fields = axisNames.map((a) => `axes.${a}.signals.${role}`).join(" ");
    return {
      kind: "identification", stage: stage.value, name: name.value,
      axes: Object.fromEntries(axisNames.map((axis) => [axis, { signals }])),
      methods: methods.filter(({ box }) => box.checked).map(({ method }) => method),
      options: { family: family.value },
    };
  };
  const check = liveCheck(form, button, problem, spec);
  stage.addEventListener("change", () => { showAxes(); check.changed(); });
  form.addEventListener("input", () => check.changed());
  form.addEventListener("change", () => check.changed());
  showAxes();
  check.changed();
  form.addEventListener("submit", (event) => {
    event.preventDefault();
    void submit(form, problem, spec());
  });
  return () => undefined;
}

interface AxisPicker {
  axis: string;
  picker: HTMLSelectElement;
  warning: HTMLElement;
  row: HTMLElement;
}

export async function renderTracking(root: HTMLElement): Promise<() => void> {
  const problem = errorBox();
  const draft = takeDraft();
  const [schemas, modelList, registry, stages] = await Promise.all([
    get<Record<string, SignalSchema>>("/api/signals/schemas"), get<Listing<Model>>("/api/models"), loadRegistry(), loadStages()]);
  const models = modelList.data;
  const stage = stagePicker(stages);
  const axes = h("select", { id: "axes", name: "axes", "data-fields": "axes" });
  const placement = select("placement", [["colocated", "co-located (loop in the stage process)"], ["remote", "remote (one query per sample)"]]);
  placement.dataset.fields = "placement";
  const name = h("input", { id: "run-name", type: "text", placeholder: "optional label", "data-fields": "name" });
  const controllerType = h("select", { id: "controller-type", name: "controller-type" });
  const controllerHint = h("small", { class: "hint", id: "controller-hint" });
  const params = h("textarea", { id: "controller-params", rows: 4, cols: 50 });
  const allowForeign = h("input", { type: "checkbox", id: "allow-foreign", "data-fields": "allow_foreign_model" });
  const allAxes = [...new Set(stages.flatMap((s) => s.axes.map((a) => a.name)))];
  const pickers: AxisPicker[] = allAxes.map((axis) => {
    const picker = h("select", { id: `model-${axis}`, name: `model-${axis}`, "data-fields": `axes.${axis}.controller.model` });
    const warning = h("p", { class: "warning hidden", id: `model-warning-${axis}`, role: "status" });
    const row = h("div", { "data-model-axis": axis }, field(`model for ${axis}`, picker), warning);
    return { axis, picker, warning, row };
  });
  const referenceOptions: [string, string][] = [[PAPER, "the paper's reference (XT section 5)"], ...presetOptions(schemas, "reference")];
  const draftReference = draft?.reference as SignalSpec | undefined;
  if (draftReference) referenceOptions.unshift(["draft", `from the signal designer (${draftReference.type})`]);
  const reference = select("reference", referenceOptions);
  const offset = h("input", { id: "initial-offset", type: "text", value: "3.0", inputmode: "decimal" });
  const button = h("button", { type: "submit", id: "launch-tracking" }, "Start tracking run");

  const form = h("form", { id: "tracking-form", class: "panel" },
    field("stage", stage), field("axes", axes), field("placement", placement), field("name", name),
    h("h3", {}, "Controller"),
    h("label", { class: "field" }, h("span", { class: "name" }, "type"), controllerType, controllerHint,
      h("span", { class: "field-error" })),
    ...pickers.map((p) => p.row),
    field("models of other stages or axes", h("span", {}, allowForeign, " offer them too (allow_foreign_model)"),
      "a model describes the axis it was identified on; another axis' model tracks worse"),
    field("parameters (JSON)", params, "'reference': 'auto' gives the controller the reference for its preview; " +
      "XT's a_f is 0.355 for a sandwich model, 0.517 for a Hammerstein one; 'a_f': 'tuned' (without n) " +
      "chooses a_f and n on the model when the run starts"),
    h("h3", {}, "Reference"),
    field("reference", reference, "on y, an xt_reference without its own shift is shifted by 79 samples (XT section 5)"),
    field("initial offset (µm)", offset, "pre-position at r(0) − offset before the reference starts"),
    button);
  root.append(h("h1", {}, "Tracking run"), problem, form);

  const chosenStage = () => stages.find((s) => s.id === stage.value);
  const chosenAxes = () => axesOf(chosenStage(), axes.value);
  const controllerInfo = () => registry.controllers[controllerType.value] as Registry["controllers"][string] | undefined;

  const showControllers = () => {
    const offered = Object.keys(registry.controllers).filter((type) => (chosenStage()?.controllers ?? [type]).includes(type));
    const before = controllerType.value;
    fillSelect(controllerType, offered.map((type) => [type, type]));
    if (controllerType.value !== before) setDefaults();
  };
  const setDefaults = () => {
    params.value = JSON.stringify(controllerInfo()?.defaults ?? {});
    controllerHint.textContent = controllerInfo()?.description ?? "";
  };
  const showModels = () => {
    const info = controllerInfo();
    const active = chosenAxes();
    for (const p of pickers) {
      p.row.classList.toggle("hidden", !active.includes(p.axis));
      const options = modelOptions(models, stage.value, p.axis, info?.models ?? [], allowForeign.checked);
      const entries: [string, string][] = options.map((o) => [o.model.id, `${o.foreign ? "⚠ other axis/stage: " : ""}${o.label}`]);
      if (!info?.model_required) entries.unshift(["", "none"]);
      if (!entries.length) entries.push(["", `no ready ${(info?.models ?? []).join(" or ")} model of ${stage.value}/${p.axis}: identify one`]);
      fillSelect(p.picker, entries);
      showWarning(p);
    }
  };
  const showWarning = (p: AxisPicker) => {
    const model = models.find((m) => m.id === p.picker.value);
    const foreign = model && chosenAxes().includes(p.axis) && modelOptions([model], stage.value, p.axis, [], true)[0]?.foreign;
    p.warning.classList.toggle("hidden", !foreign);
    p.warning.textContent = foreign && model
      ? `⚠ ${model.id} was identified on ${origin(model)}, not on ${stage.value}/${p.axis}: it describes another axis' dynamics`
      : "";
    p.picker.classList.toggle("foreign", Boolean(foreign));
  };

  const spec = () => {
    let extra: Record<string, unknown>;
    try {
      extra = params.value.trim() ? JSON.parse(params.value) : {};
      if (!extra || typeof extra !== "object" || Array.isArray(extra)) throw new Error("not an object");
    } catch (error) {
      params.classList.add("invalid");
      throw new Error(`controller parameters: not a JSON object (${(error as Error).message})`);
    }
    params.classList.remove("invalid");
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
    const active = chosenAxes();
    params.dataset.fields = active.map((a) => `axes.${a}.controller`).join(" ");
    reference.dataset.fields = active.map((a) => `axes.${a}.reference`).join(" ");
    offset.dataset.fields = active.map((a) => `axes.${a}.initial_offset_um`).join(" ");
    const offsetValue = Number(offset.value);
    const axisSpecs = Object.fromEntries(active.map((axis) => {
      const model = pickers.find((p) => p.axis === axis)?.picker.value;
      const controller: Record<string, unknown> = { type: controllerType.value, ...extra };
      if (model) controller.model = model;
      // ff_pid tunes its PID on a model too: the same one unless the parameters name another.
      if (model && controller.type === "ff_pid" && controller.tuning && !controller.tuning_model) controller.tuning_model = model;
      return [axis, { controller, reference: referenceFor(axis),
        initial_offset_um: offset.value.trim() && Number.isFinite(offsetValue) ? offsetValue : offset.value }];
    }));
    return { kind: "tracking", stage: stage.value, placement: placement.value, name: name.value, axes: axisSpecs,
      ...(allowForeign.checked ? { allow_foreign_model: true } : {}) };
  };

  const check = liveCheck(form, button, problem, spec);
  stage.addEventListener("change", () => { fillSelect(axes, axisChoices(chosenStage())); showControllers(); showModels(); });
  axes.addEventListener("change", () => showModels());
  controllerType.addEventListener("change", () => { setDefaults(); showModels(); });
  allowForeign.addEventListener("change", () => showModels());
  pickers.forEach((p) => p.picker.addEventListener("change", () => showWarning(p)));
  form.addEventListener("input", () => check.changed());
  form.addEventListener("change", () => check.changed());
  fillSelect(axes, axisChoices(chosenStage()));
  showControllers();
  setDefaults();
  showModels();
  check.changed();
  form.addEventListener("submit", (event) => {
    event.preventDefault();
    try {
      void submit(form, problem, spec());
    } catch (error) {
      showError(problem, error);
    }
  });
  return () => undefined;
}
