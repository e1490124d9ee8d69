// Models: the comparison table (where each model comes from — stage, axis, plant, source
// run, method, family, created — and max / RMS error, fit % on its validation record, its
// procedure's provenance as written) and validation plots — measured against simulated, and
// the error — for any record: a named segment of an identification run (degenerate, sweep,
// held-out, validation, … of each axis: one click), any range of a run's record, or a CSV file
// with columns u and y. The simulation is the backend's (/api/models/{id}/simulate); the
// figures on the chosen record are computed here, the way piezolab/metrics.py does.

import { get, post } from "../api";
import { badge, errorBox, h, num, select, showError, table, time } from "../dom";
import { kvTable } from "../kvtable";
import { origin } from "../modelchoice";
import { TimePlot } from "../plots/timeplot";
import type { Listing, Model, Run, RunData } from "../types";

const COLORS = ["#c62828", "#2e7d32", "#6a1b9a", "#b35900", "#00838f", "#5d4037"];
const MAX_RECORD = 20_000; // the most /api/runs/{id}/data returns undecimated (its max_points limit)

export interface RecordData {
  label: string;
  fs: number;
  u: number[];
  y: number[];
}

/** Max |e|, RMS e and fit % = 100·(1 − ‖y − ŷ‖ / ‖y − mean(y)‖) (piezolab/metrics.py). */
export function validationFigures(y: number[], yHat: number[]): { max_err: number; rms_err: number; fit_pct: number } {
  let max = 0, sum2 = 0, mean = 0;
  y.forEach((v) => (mean += v));
  mean /= y.length || 1;
  let dev2 = 0;
  y.forEach((v, i) => {
    const e = v - yHat[i];
    max = Math.max(max, Math.abs(e));
    sum2 += e * e;
    dev2 += (v - mean) * (v - mean);
  });
  return { max_err: max, rms_err: Math.sqrt(sum2 / (y.length || 1)), fit_pct: 100 * (1 - Math.sqrt(sum2) / Math.sqrt(dev2 || 1)) };
}

function parseCsv(text: string, fs: number, label: string): RecordData {
  const lines = text.trim().split(/\r?\n/);
  const header = lines[0].split(",").map((name) => name.trim());
  const iu = header.indexOf("u"), iy = header.indexOf("y");
  if (iu < 0 || iy < 0) throw new Error(`file: the header needs columns u and y, it has ${header.join(", ")}`);
  const u: number[] = [], y: number[] = [];
  lines.slice(1).forEach((line, row) => {
    const cells = line.split(",");
    const a = Number(cells[iu]), b = Number(cells[iy]);
    if (!Number.isFinite(a) || !Number.isFinite(b)) throw new Error(`file: row ${row + 2} is not two numbers u, y`);
    u.push(a); y.push(b);
  });
  if (!(fs > 0)) throw new Error("fs: give the CSV's sample rate (Hz), a positive number");
  return { label, fs, u, y };
}

export async function renderModels(root: HTMLElement, query: URLSearchParams): Promise<() => void> {
  const problem = errorBox();
  const validationProblem = errorBox();
  const modelsTable = h("div", { id: "models-table" });
  const stageFilter = h("select", { id: "models-stage" });
  const axisFilter = h("select", { id: "models-axis" });
  const source = select("record-source", [["run", "a run's record"], ["csv", "a CSV file (u, y)"]]);
  const runPicker = h("select", { id: "record-run" });
  const axisPicker = h("select", { id: "record-axis" });
  const segments = h("div", { id: "segments", class: "row" });
  const fileInput = h("input", { id: "record-file", type: "file", accept: ".csv,text/csv" });
  const csvFs = h("input", { id: "record-fs", type: "text", value: "30000", inputmode: "decimal" });
  const fromInput = h("input", { id: "record-from", type: "text", inputmode: "numeric", placeholder: "0", size: 8 });
  const toInput = h("input", { id: "record-to", type: "text", inputmode: "numeric", placeholder: "end", size: 8 });
  const runFields = h("div", {}, h("div", { class: "row" }, h("label", {}, "run ", runPicker), h("label", {}, "axis ", axisPicker),
    h("label", { title: "an identification run plays its records one after the other, each from rest" },
      "samples from ", fromInput), h("label", {}, "to ", toInput)), segments);
  const csvFields = h("div", { class: "row hidden" }, fileInput, h("label", {}, "fs (Hz) ", csvFs));
  const simulateButton = h("button", { id: "simulate" }, "Simulate the ticked models on this record");
  const comparison = h("div", { id: "validation-table" });
  const plotSlot = h("div", { class: "plots" });

  root.append(
    h("h1", {}, "Models"),
    problem,
    h("div", { class: "row" }, h("label", {}, "stage ", stageFilter), h("label", {}, "axis ", axisFilter)),
    h("p", { class: "muted" }, "Figures measured on each model's validation record when it was identified (free run)."),
    modelsTable,
    h("h2", {}, "Validation on a record"),
    h("p", { class: "muted" }, "Simulates the ticked models on the record's command and compares with its measured position (the paper's Fig. 7)."),
    h("div", { class: "row" }, h("label", {}, "record ", source)), runFields, csvFields,
    simulateButton, validationProblem, comparison, plotSlot);

  let models: Model[] = [];
  let runs: Run[] = [];
  const ticked = new Set<string>((query.get("model") ?? "").split(",").filter(Boolean));
  let plots: TimePlot[] = [];

  const renderTable = () => {
    const shown = models.filter((m) => (!stageFilter.value || m.stage === stageFilter.value) && (!axisFilter.value || m.axis === axisFilter.value));
    const rows = shown.map((model) => {
      const box = h("input", { type: "checkbox", "data-model": model.id, checked: ticked.has(model.id), disabled: model.status !== "ready" });
      box.addEventListener("change", () => (box.checked ? ticked.add(model.id) : ticked.delete(model.id)));
      const m = model.metrics ?? {};
      const procedure = model.procedure
        ? h("details", { "data-procedure": model.id }, h("summary", {}, "procedure"), kvTable(model.procedure)) : "";
      // The hysteresis families the procedure fitted, with the held-out errors it chose by.
      const families = model.families
        ? h("details", { "data-families": model.id }, h("summary", {}, `families (${model.family ?? "?"} chosen)`),
          table(["family", "held-out max |e| (µm)", "held-out RMS e (µm)", "identification RMS e (µm)", ""],
            Object.entries(model.families).map(([name, f]) => [name, num(f.heldout_max_err_um), num(f.heldout_rms_err_um),
              num(f.identification_rms_um), name === model.family ? "chosen" : ""]), { class: "compact" })) : "";
      // What the procedure noticed about its records (e.g. a validation record beyond their range).
      const warnings = (model.warnings ?? []).map((text) => h("div", { class: "warning", "data-model-warning": model.id }, text));
      return [box, h("div", {}, model.name || "—", h("div", {}, h("code", { class: "small" }, model.id)), ...warnings,
        families, procedure),
        model.method ?? "?", model.stage ?? "—", model.axis ?? "—", model.plant ?? "—",
        model.source_run ? h("a", { href: `#/runs/${encodeURIComponent(model.source_run)}` }, model.source_run) : "—",
        model.family ?? "—", time(model.created ?? null), badge(model.status),
        num(m.max_err_um), num(m.rms_err_um), num(m.fit_pct), model.error ?? ""];
    });
    modelsTable.replaceChildren(rows.length
      ? table(["", "model", "method", "stage", "axis", "plant", "source run", "family", "created", "status",
        "max |e| (µm)", "RMS e (µm)", "fit %", "error"], rows, { id: "models", class: "metrics" })
      : h("p", { class: "muted" }, "no models here yet: run an identification (Identify)"));
  };

  const chosenRun = () => runs.find((r) => r.id === runPicker.value);
  /** The run's axes (from its spec) and, for an identification run, its named records as buttons. */
  const renderSegments = () => {
    const run = chosenRun();
    const axes = Object.keys((run?.spec?.axes as Record<string, unknown> | undefined) ?? { x: {} });
    const before = axisPicker.value;
    axisPicker.replaceChildren(...axes.map((a) => h("option", { value: a, selected: a === before }, a)));
    const ranges = run?.records?.[axisPicker.value] ?? {};
    const buttons = Object.entries(ranges).map(([role, [start, end]]) => {
      const button = h("button", { type: "button", "data-segment": role, title: `samples ${start}…${end}` },
        `${axisPicker.value}.${role} (${end - start})`);
      button.addEventListener("click", () => {
        fromInput.value = String(start);
        toInput.value = String(end);
        segments.querySelectorAll("button").forEach((b) => b.classList.toggle("active", b === button));
        void simulate();
      });
      return button;
    });
    segments.replaceChildren(...(buttons.length ? [h("span", { class: "muted" }, "records: "), ...buttons] : []));
  };

  const loadRecord = async (): Promise<RecordData> => {
    if (source.value === "csv") {
      const file = fileInput.files?.[0];
      if (!file) throw new Error("file: choose a CSV file with columns u and y");
      return parseCsv(await file.text(), Number(csvFs.value), file.name);
    }
    const runId = runPicker.value;
    if (!runId) throw new Error("run: there is no finished run to take a record from");
    const axis = axisPicker.value;
    const bound = (input: HTMLInputElement, name: string): number | undefined => {
      const text = input.value.trim();
      if (!text) return undefined;
      const value = Number(text);
      if (!Number.isInteger(value) || value < 0) throw new Error(`${name}: a sample index ≥ 0, got ${JSON.stringify(text)}`);
      return value;
    };
    const from = bound(fromInput, "samples from") ?? 0, to = bound(toInput, "samples to");
    if (to !== undefined && to - from < 2) throw new Error(`samples to: must be at least 2 past samples from (${from})`);
    const range = `&start=${from}${to !== undefined ? `&end=${to}` : ""}`;
    const data = await get<RunData>(`/api/runs/${encodeURIComponent(runId)}/data?max_points=${MAX_RECORD}${range}`);
    const span = data.k.length ? (data.end ?? data.n_samples) - (data.start ?? 0) : 0;
    if (data.decimation > 1) {
      throw new Error(`run: samples ${from}…${data.end ?? data.n_samples} are ${span} samples, more than the ${MAX_RECORD} ` +
        "a validation here simulates; choose one of the run's records or a shorter range");
    }
    // The command the stage applied (after its clamp), as the identification itself uses.
    const u = data.columns[`${axis}.applied`] ?? data.columns[`${axis}.command`], y = data.columns[`${axis}.measured`];
    if (!u || !y) throw new Error(`axis: run ${runId} has no ${axis}.command and ${axis}.measured columns`);
    const firstGap = u.findIndex((v, i) => v === null || y[i] === null);
    if (firstGap >= 0) throw new Error(`run: sample ${from + firstGap} of axis ${axis} is missing (NaN) in the log`);
    return { label: `${runId} (${axis}, samples ${from}…${from + u.length})`, fs: data.fs, u: u as number[], y: y as number[] };
  };

  const simulate = async () => {
    showError(validationProblem, null);
    comparison.replaceChildren();
    plots.forEach((p) => p.destroy());
    plots = [];
    const chosen = models.filter((model) => ticked.has(model.id) && model.status === "ready");
    try {
      if (!chosen.length) throw new Error("models: tick at least one ready model");
      const record = await loadRecord();
      const simulated = await Promise.all(chosen.map((model) =>
        post<{ y: number[] }>(`/api/models/${encodeURIComponent(model.id)}/simulate`, { u: record.u })));
      const t = record.u.map((_, i) => i / record.fs);
      const series = chosen.map((model, i) => ({ label: `${model.method} ${origin(model)} ${model.id.slice(0, 8)}`, color: COLORS[i % COLORS.length] }));
      const rows = chosen.map((model, i) => {
        const f = validationFigures(record.y, simulated[i].y);
        return [h("code", {}, model.id), model.method ?? "?", origin(model), num(f.max_err), num(f.rms_err), num(f.fit_pct)];
      });
      comparison.replaceChildren(h("p", { id: "validation-record" }, `on ${record.label}: ${record.u.length} samples at ${num(record.fs)} Hz`),
        table(["model", "method", "identified on", "max |e| (µm)", "RMS e (µm)", "fit %"], rows, { id: "validation", class: "metrics" }));
      const fit = new TimePlot(plotSlot, { title: "measured and simulated", yLabel: "µm",
        series: [{ label: "measured", color: "#222" }, ...series.map((s) => ({ ...s, dash: [5, 3] }))] });
      fit.setData(t, [record.y, ...simulated.map((s) => s.y)]);
      const error = new TimePlot(plotSlot, { title: "error (measured − simulated)", yLabel: "µm", series });
      error.setData(t, simulated.map((s) => record.y.map((v, i) => v - s.y[i])));
      plots = [fit, error];
    } catch (error) {
      showError(validationProblem, error);
    }
  };

  source.addEventListener("change", () => {
    runFields.classList.toggle("hidden", source.value !== "run");
    csvFields.classList.toggle("hidden", source.value !== "csv");
  });
  simulateButton.addEventListener("click", () => void simulate());
  stageFilter.addEventListener("change", renderTable);
  axisFilter.addEventListener("change", renderTable);
  runPicker.addEventListener("change", () => { fromInput.value = ""; toInput.value = ""; renderSegments(); });
  axisPicker.addEventListener("change", () => { fromInput.value = ""; toInput.value = ""; renderSegments(); });

  try {
    const [modelList, runList] = await Promise.all([get<Listing<Model>>("/api/models"), get<Listing<Run>>("/api/runs?status=succeeded")]);
    models = modelList.data;
    runs = runList.data;
    const filterOptions = (values: (string | null | undefined)[], all: string) =>
      [h("option", { value: "" }, all), ...[...new Set(values.filter((v): v is string => Boolean(v)))].sort().map((v) => h("option", { value: v }, v))];
    stageFilter.replaceChildren(...filterOptions(models.map((m) => m.stage), "every stage"));
    axisFilter.replaceChildren(...filterOptions(models.map((m) => m.axis), "every axis"));
    const wantRun = query.get("run");
    if (wantRun) {
      const run = runList.data.find((r) => r.id === wantRun);
      // A run's own models are ticked, and its record chosen.
      Object.values(run?.models ?? {}).forEach((byMethod) => Object.values(byMethod).forEach((id) => ticked.add(id)));
    }
    runPicker.replaceChildren(...runList.data.map((run) =>
      h("option", { value: run.id, selected: run.id === wantRun }, `${run.name || run.id} · ${run.kind} · ${run.stage}`)));
    renderTable();
    renderSegments();
  } catch (error) {
    showError(problem, error);
  }
  return () => plots.forEach((p) => p.destroy());
}
