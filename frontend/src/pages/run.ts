// Run view: while the run goes, live plots from /api/runs/{id}/live (per axis: position
// and reference, command; the tracking error; the XY trajectory with equal scales);
// after it ends, the whole record from /api/runs/{id}/data (the min/max envelope for the
// time plots, decimated along the path for the XY plot), the metrics table (a compound
// run's certificate as its own table, with units) and the models the run produced or used,
// with where they came from. A record shorter than a second went by too fast to watch: it is
// replayed at the end, slowed down to last a few seconds.

import { ApiError, get, wsUrl } from "../api";
import { certificateTable, filterChoiceTable } from "../kvtable";
import { isForeign, origin } from "../modelchoice";
import { everyNth } from "../plots/ticks";
import { badge, duration, errorBox, h, num, progressBar, showError, table, time } from "../dom";
import { LiveBuffer } from "../livebuffer";
import { TimePlot } from "../plots/timeplot";
import { XYPlot } from "../plots/xyplot";
import { latest, runButtons } from "../runactions";
import { TERMINAL, type LiveMessage, type Model, type Run, type RunData } from "../types";

const REDRAW_MS = 200; // at most five redraws a second: the page stays responsive
const ENVELOPE_POINTS = 4_000; // the finished record's time plots: min and max of 2000 buckets (two per pixel)
const PATH_POINTS = 20_000; // its XY plot: samples along the path
const JUST_ENDED_S = 10.0; // a run that ended this recently when its page opens is replayed too
const REPLAY_BELOW_S = 1.0; // records shorter than this are replayed when they end…
const REPLAY_S = 4.0; // …over this long

interface AxisPlots {
  position: TimePlot;
  command: TimePlot;
}

export async function renderRun(root: HTMLElement, id: string): Promise<() => void> {
  const problem = errorBox();
  const header = h("div", { id: "run-header", class: "run-header" });
  const live = h("p", { id: "live-state", class: "muted" });
  const plots = h("div", { id: "run-plots", class: "plots" });
  const results = h("div", { id: "run-results" });
  root.append(h("h1", {}, "Run ", h("code", {}, id)), problem, header, live, plots, results);

  performance.mark("run-page");  // bench runpage reads these marks: where a page load's time goes
  let run = await get<Run>(`/api/runs/${encodeURIComponent(id)}`);
  performance.mark("run-state");
  const buffer = new LiveBuffer();
  let pathBuffer: LiveBuffer | null = null; // the finished record along its XY path
  // Replay a short record when its end is news to this page: the page watched the run (it
  // was queued or running when opened; a 0.17 s run may end before any live sample arrives)
  // or the run ended just before the page opened (launched from the console, then opened).
  let watchedLive = !TERMINAL.includes(run.status) ||
    (run.finished != null && Date.now() / 1000 - run.finished < JUST_ENDED_S);
  let replayFrame: number | undefined;
  const axisPlots = new Map<string, AxisPlots>();
  let errorPlot: TimePlot | null = null;
  let xyPlot: XYPlot | null = null;
  let socket: WebSocket | null = null;
  let redrawTimer: number | undefined;
  let closed = false;

  const renderHeader = () => {
    header.replaceChildren(
      h("div", { class: "row" }, badge(run.status), progressBar(run.progress),
        h("span", { class: "muted" }, `${Math.round((run.progress || 0) * 100)} % ${run.message ?? ""}`)),
      table(["name", "kind", "stage", "created", "started", "duration", "samples"], [[
        run.name || "—", run.kind, run.stage, time(run.created), time(run.started ?? null),
        duration(run.started ?? null, run.finished ?? null), String(run.samples ?? 0)]], { class: "compact" }),
      run.reason ? h("p", { class: `reason status-${run.status}`, id: "run-reason" }, `reason: ${run.reason}`) : "",
      h("div", { class: "row" }, ...runButtons(run, (error) => showError(problem, error), (updated) => {
        run = latest(run, updated);  // the end's event may have come first
        renderHeader();
      })));
  };

  const ensurePlots = () => {
    for (const axis of buffer.axes()) {
      if (axisPlots.has(axis)) continue;
      const section = h("section", { class: "panel", "data-axis": axis }, h("h3", {}, `axis ${axis}`));
      plots.append(section);
      axisPlots.set(axis, {
        // The reference is drawn over the measured position (dashed), so it shows where they agree.
        position: new TimePlot(section, { title: `${axis}: position and reference`, yLabel: "µm", series: [
          { label: "measured", color: "#1f6feb" }, { label: "reference", color: "#e65100", dash: [6, 4] }] }),
        command: new TimePlot(section, { title: `${axis}: command`, yLabel: "V", series: [{ label: "command", color: "#b35900" }] }),
      });
    }
    const axes = buffer.axes();
    const hasReference = axes.some((axis) => buffer.column(`${axis}.reference`));
    if (hasReference && !errorPlot) {
      const section = h("section", { class: "panel" }, h("h3", {}, "tracking error"));
      plots.append(section);
      errorPlot = new TimePlot(section, { title: "tracking error (reference − measured)", yLabel: "µm",
        series: axes.map((axis, i) => ({ label: axis, color: ["#c62828", "#2e7d32", "#6a1b9a"][i % 3] })) });
    }
    if (axes.includes("x") && axes.includes("y") && !xyPlot) {
      const section = h("section", { class: "panel" }, h("h3", {}, "XY trajectory"));
      plots.append(section);
      xyPlot = new XYPlot(section, "XY trajectory (equal scales)");
    }
  };

  const errorColumn = (axis: string): (number | null)[] => {
    const given = buffer.column(`${axis}.error`);
    if (given) return given;
    const r = buffer.column(`${axis}.reference`) ?? [];
    const y = buffer.column(`${axis}.measured`) ?? [];
    return r.map((value, i) => (value === null || y[i] === null || y[i] === undefined ? null : value - (y[i] as number)));
  };

  /** Draw what is known; ``upTo`` (a sample index) draws only the record before it (a replay). */
  const redraw = (upTo = Infinity) => {
    redrawTimer = undefined;
    if (closed) return;
    ensurePlots();
    const shown = upTo === Infinity ? buffer.k.length : buffer.k.findIndex((k) => k > upTo);
    const count = shown < 0 ? buffer.k.length : shown;
    const cut = <T,>(values: T[]) => (count === values.length ? values : values.slice(0, count));
    const t = cut(buffer.times());
    const none = t.map(() => null);
    const column = (name: string) => { const c = buffer.column(name); return c ? cut(c) : none; };
    for (const [axis, p] of axisPlots) {
      p.position.setData(t, [column(`${axis}.measured`), column(`${axis}.reference`)]);
      p.command.setData(t, [column(`${axis}.command`)]);
    }
    const axes = [...axisPlots.keys()];
    errorPlot?.setData(t, axes.map((axis) => cut(errorColumn(axis))));
    const xy = pathBuffer ?? buffer;
    const xyCount = upTo === Infinity ? xy.k.length : (() => { const i = xy.k.findIndex((k) => k > upTo); return i < 0 ? xy.k.length : i; })();
    const xyColumn = (name: string) => (xy.column(name) ?? []).slice(0, xyCount);
    xyPlot?.setData([
      { label: "measured", color: "#1f6feb", x: xyColumn("x.measured"), y: xyColumn("y.measured") },
      { label: "reference", color: "#e65100", dash: [6, 4], x: xyColumn("x.reference"), y: xyColumn("y.reference") },
    ]);
    plots.dataset.samples = String(buffer.k.length);
  };

  /** Play the finished record again over REPLAY_S (it lasted less than REPLAY_BELOW_S). */
  const replay = (nSamples: number, fs: number) => {
    window.cancelAnimationFrame(replayFrame ?? 0);
    const seconds = nSamples / fs;
    const started = performance.now();
    plots.dataset.replay = "playing";
    live.textContent = `replay of the ${(seconds * 1000).toFixed(0)} ms record, ${Math.round(REPLAY_S / seconds)}× slower than it ran`;
    const frame = () => {
      if (closed) return;
      const fraction = Math.min(1, (performance.now() - started) / (REPLAY_S * 1000));
      redraw(fraction * nSamples);
      if (fraction < 1) {
        replayFrame = window.requestAnimationFrame(frame);
      } else {
        plots.dataset.replay = "done";
        live.textContent = `record from the log: ${nSamples} samples at ${num(fs)} Hz (replayed ${Math.round(REPLAY_S / seconds)}× slower)`;
      }
    };
    replayFrame = window.requestAnimationFrame(frame);
  };

  const scheduleRedraw = () => {
    if (redrawTimer === undefined) redrawTimer = window.setTimeout(redraw, REDRAW_MS);
  };

  const finish = async () => {
    socket?.close();
    socket = null;
    try {
      const path = `/api/runs/${encodeURIComponent(id)}/data`;
      const twoAxes = ["x", "y"].every((axis) => axis in ((run.spec?.axes as Record<string, unknown>) ?? {}));
      const pathColumns = (run.kind === "tracking" ? ["measured", "reference"] : ["measured"])
        .flatMap((signal) => [`x.${signal}`, `y.${signal}`]).join(",");
      // The time plots draw measured, command (and reference and the error, which the backend
      // derives before it takes the envelope); the XY plot the measured path and the reference.
      const axes = Object.keys((run.spec?.axes as Record<string, unknown>) ?? {});
      const timeColumns = (run.kind === "tracking" ? ["measured", "reference", "command", "error"] : ["measured", "command"])
        .flatMap((signal) => axes.map((axis) => `${axis}.${signal}`)).join(",");
      const [data, along] = await Promise.all([
        get<RunData>(`${path}?max_points=${ENVELOPE_POINTS}&decimate=envelope&columns=${timeColumns}`),
        twoAxes ? get<RunData>(`${path}?max_points=${PATH_POINTS}&decimate=path&columns=${pathColumns}`) : Promise.resolve(null)]);
      performance.mark("run-data");
      buffer.replace(data);
      if (along) { pathBuffer = new LiveBuffer(); pathBuffer.replace(along); }
      live.textContent = `record from the log: ${data.n_samples} samples at ${num(data.fs)} Hz` +
        (data.mode === "envelope" ? `, the min and max of every ${2 * data.decimation} samples shown` : "");
      plots.dataset.mode = data.mode ?? "stride";
      const seconds = data.n_samples / (data.fs || 1);
      if (data.n_samples > 0 && seconds < REPLAY_BELOW_S) {
        const again = h("button", { id: "replay", type: "button" }, "▶ replay");
        again.addEventListener("click", () => replay(data.n_samples, data.fs));
        live.after(again);
        if (watchedLive) replay(data.n_samples, data.fs);
        else redraw();
      } else {
        redraw();
      }
      performance.mark("run-plots");
    } catch (error) {
      // A run that failed before recording has no data; say so rather than hide it.
      live.textContent = "";
      showError(problem, error);
    }
    void renderResults(run, results);
  };

  const onMessage = (message: LiveMessage) => {
    if (message.type === "samples") {
      buffer.append(message.k0, message.decimation, message.fs, message.columns);
      watchedLive = true;
      live.textContent = `live: ${buffer.received} samples received (${everyNth(message.decimation)} of the stage's ${num(message.fs)} Hz)`;
      live.dataset.received = String(buffer.received);
      scheduleRedraw();
    } else if (message.type === "progress") {
      run = { ...run, progress: message.progress, message: message.message ?? run.message };
      renderHeader();
    } else if (message.type === "error") {
      showError(problem, new ApiError(0, message.error.code, message.error.message));
    } else if (message.type === "state") {
      run = message.run;
      renderHeader();
      if (TERMINAL.includes(run.status)) void finish();
    }
  };

  const connect = () => {
    socket = new WebSocket(wsUrl(`/api/runs/${encodeURIComponent(id)}/live`));
    socket.onmessage = (event) => {
      try {
        onMessage(JSON.parse(event.data) as LiveMessage);
      } catch (error) {
        showError(problem, error);
      }
    };
    socket.onclose = (event) => {
      if (closed || TERMINAL.includes(run.status)) return;
      // Dropped while the run goes: fetch the run (it may have just ended) and reconnect.
      live.textContent = `live connection closed (${event.code}); reconnecting`;
      window.setTimeout(async () => {
        if (closed) return;
        try {
          run = await get<Run>(`/api/runs/${encodeURIComponent(id)}`);
          renderHeader();
          if (TERMINAL.includes(run.status)) void finish();
          else connect();
        } catch (error) {
          showError(problem, error);
        }
      }, 1000);
    };
  };

  renderHeader();
  if (TERMINAL.includes(run.status)) {
    void finish();
  } else {
    live.textContent = run.status === "queued" ? "queued: waiting for the stage" : "connecting…";
    connect();
  }
  return () => {
    closed = true;
    window.cancelAnimationFrame(replayFrame ?? 0);
    socket?.close();
    window.clearTimeout(redrawTimer);
    for (const p of axisPlots.values()) { p.position.destroy(); p.command.destroy(); }
    errorPlot?.destroy();
    xyPlot?.destroy();
  };
}

/** The metrics table (and certificates) and the models of a finished run, with their origin. */
async function renderResults(run: Run, root: HTMLElement): Promise<void> {
  root.replaceChildren();
  const metrics = run.metrics ?? {};
  if (Object.keys(metrics).length) {
    root.append(h("h2", {}, "Metrics"), metricsTable(metrics));
    for (const [axis, figures] of Object.entries(metrics)) {
      const certificate = (figures as Record<string, unknown> | null)?.certificate;
      if (certificate && typeof certificate === "object") root.append(certificateTable(certificate as Record<string, unknown>, axis));
      const filter = (figures as Record<string, unknown> | null)?.imc_filter;
      if (filter && typeof filter === "object") root.append(filterChoiceTable(filter as Record<string, unknown>, axis));
    }
  } else if (run.status === "succeeded") {
    root.append(h("p", { class: "muted" }, "this run reported no metrics"));
  }
  const models = run.models ?? {};
  const ids = [...new Set(Object.values(models).flatMap((byMethod) => Object.values(byMethod)))];
  const known = new Map<string, Model>();
  await Promise.all(ids.map(async (modelId) => {
    try { known.set(modelId, await get<Model>(`/api/models/${encodeURIComponent(modelId)}`)); } catch { /* shown without its origin */ }
  }));
  const warnings: HTMLElement[] = [];
  const rows = Object.entries(models).flatMap(([axis, byMethod]) =>
    Object.entries(byMethod).map(([method, modelId]) => {
      const model = known.get(modelId);
      if (run.kind === "tracking" && model && isForeign(model, run.stage, axis)) {
        warnings.push(h("p", { class: "warning", "data-foreign": modelId },
          `⚠ axis ${axis} was controlled with a model identified on ${origin(model)} (allow_foreign_model)`));
      }
      return [axis, method,
        h("a", { href: `#/models?model=${encodeURIComponent(modelId)}&run=${encodeURIComponent(run.id)}` }, modelId),
        model ? origin(model) : "—", model?.family ?? "—"];
    }));
  if (rows.length) {
    root.append(h("h2", {}, run.kind === "identification" ? "Models it produced" : "Models it used"), ...warnings,
      table(["axis", "method", "model", "identified on", "family"], rows, { id: "run-models" }));
    if (run.kind === "identification") {
      root.append(h("p", {}, h("a", { href: `#/models?run=${encodeURIComponent(run.id)}` }, "Compare these models on a record →")));
    }
  }
}

/**
 * ``{axis: {max_err_um, ...}}`` (tracking) or ``{axis: {method: {max_err_um, ...}}}``
 * (identification) as one table: a row per axis (and method), a column per figure.
 */
export function metricsTable(metrics: Record<string, unknown>): HTMLTableElement {
  const rows: { axis: string; method: string; values: Record<string, unknown> }[] = [];
  for (const [axis, value] of Object.entries(metrics)) {
    if (!value || typeof value !== "object") continue;
    const entries = Object.entries(value as Record<string, unknown>);
    if (entries.every(([, v]) => v && typeof v === "object")) {
      for (const [method, figures] of entries) rows.push({ axis, method, values: figures as Record<string, unknown> });
    } else {
      rows.push({ axis, method: "", values: value as Record<string, unknown> });
    }
  }
  // Nested figures (a compound run's certificate) get their own table below; lists are joined.
  const keys = [...new Set(rows.flatMap((row) => Object.keys(row.values)))]
    .filter((key) => !rows.some((row) => { const v = row.values[key]; return v && typeof v === "object" && !Array.isArray(v); }));
  const cell = (value: unknown) => (Array.isArray(value) ? value.map((v) => num(v)).join(", ") : num(value));
  const withMethod = rows.some((row) => row.method);
  return table(["axis", ...(withMethod ? ["method"] : []), ...keys],
    rows.map((row) => [row.axis, ...(withMethod ? [row.method] : []), ...keys.map((key) => cell(row.values[key]))]),
    { id: "metrics", class: "metrics" });
}
