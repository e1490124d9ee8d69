// Run view: while the run goes, live plots from /api/runs/{id}/live (per axis: position
// and reference, command; the tracking error; the XY trajectory with equal scales);
// after it ends, the whole record from /api/runs/{id}/data, the metrics table and the
// models the run produced or used.

import { ApiError, get, wsUrl } from "../api";
import { badge, duration, errorBox, h, num, progressBar, showError, table, time } from "../dom";
import { LiveBuffer } from "../livebuffer";
import { TimePlot } from "../plots/timeplot";
import { XYPlot } from "../plots/xyplot";
import { runButtons } from "../runactions";
import { TERMINAL, type LiveMessage, type Run, type RunData } from "../types";

const REDRAW_MS = 200; // at most five redraws a second: the page stays responsive
const DATA_POINTS = 20_000; // the finished record, decimated by the backend for display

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

  let run = await get<Run>(`/api/runs/${encodeURIComponent(id)}`);
  const buffer = new LiveBuffer();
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
        run = updated;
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

  const redraw = () => {
    redrawTimer = undefined;
    if (closed) return;
    ensurePlots();
    const t = buffer.times();
    const none = t.map(() => null);
    for (const [axis, p] of axisPlots) {
      p.position.setData(t, [buffer.column(`${axis}.measured`) ?? none, buffer.column(`${axis}.reference`) ?? none]);
      p.command.setData(t, [buffer.column(`${axis}.command`) ?? none]);
    }
    const axes = [...axisPlots.keys()];
    errorPlot?.setData(t, axes.map(errorColumn));
    xyPlot?.setData([
      { label: "measured", color: "#1f6feb", x: buffer.column("x.measured") ?? [], y: buffer.column("y.measured") ?? [] },
      { label: "reference", color: "#e65100", dash: [6, 4], x: buffer.column("x.reference") ?? [], y: buffer.column("y.reference") ?? [] },
    ]);
    plots.dataset.samples = String(buffer.k.length);
  };

  const scheduleRedraw = () => {
    if (redrawTimer === undefined) redrawTimer = window.setTimeout(redraw, REDRAW_MS);
  };

  const finish = async () => {
    socket?.close();
    socket = null;
    try {
      const data = await get<RunData>(`/api/runs/${encodeURIComponent(id)}/data?max_points=${DATA_POINTS}`);
      buffer.replace(data);
      live.textContent = `record from the log: ${data.n_samples} samples at ${num(data.fs)} Hz` +
        (data.decimation > 1 ? `, every ${data.decimation}th shown` : "");
      redraw();
    } catch (error) {
      // A run that failed before recording has no data; say so rather than hide it.
      live.textContent = "";
      showError(problem, error);
    }
    renderResults(run, results);
  };

  const onMessage = (message: LiveMessage) => {
    if (message.type === "samples") {
      buffer.append(message.k0, message.decimation, message.fs, message.columns);
      live.textContent = `live: ${buffer.received} samples received (every ${message.decimation}th of the stage's ${num(message.fs)} Hz)`;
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
    socket?.close();
    window.clearTimeout(redrawTimer);
    for (const p of axisPlots.values()) { p.position.destroy(); p.command.destroy(); }
    errorPlot?.destroy();
    xyPlot?.destroy();
  };
}

/** The metrics table and the models of a finished run. */
function renderResults(run: Run, root: HTMLElement): void {
  root.replaceChildren();
  const metrics = run.metrics ?? {};
  if (Object.keys(metrics).length) {
    root.append(h("h2", {}, "Metrics"), metricsTable(metrics));
  } else if (run.status === "succeeded") {
    root.append(h("p", { class: "muted" }, "this run reported no metrics"));
  }
  const models = run.models ?? {};
  const rows = Object.entries(models).flatMap(([axis, byMethod]) =>
    Object.entries(byMethod).map(([method, modelId]) => [axis, method,
      h("a", { href: `#/models?model=${encodeURIComponent(modelId)}&run=${encodeURIComponent(run.id)}` }, modelId)]));
  if (rows.length) {
    root.append(h("h2", {}, run.kind === "identification" ? "Models it produced" : "Models it used"),
      table(["axis", "method", "model"], rows, { id: "run-models" }));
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
  const keys = [...new Set(rows.flatMap((row) => Object.keys(row.values)))];
  const withMethod = rows.some((row) => row.method);
  return table(["axis", ...(withMethod ? ["method"] : []), ...keys],
    rows.map((row) => [row.axis, ...(withMethod ? [row.method] : []), ...keys.map((key) => num(row.values[key]))]),
    { id: "metrics", class: "metrics" });
}
