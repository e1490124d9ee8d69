// The header's stage picker, its always-visible STOP button — a halt in Bluesky's sense
// (POST /api/stages/{id}/halt): the chosen stage goes to its safe state now, and the run
// running on it ends aborted, keeping what it recorded — and a live readout of the stage's
// measured position between runs (GET /api/stages/{id}, once a second), as a vendor's
// console shows it.

import { get, post } from "./api";
import { h, num, showError, errorBox } from "./dom";
import { onRunChange } from "./events";
import type { Listing, Run, Stage } from "./types";

const KEY = "piezolab.stage";
const READOUT_MS = 1000;
let stages: Stage[] = [];
const changeListeners = new Set<(stage: string) => void>();

export function currentStage(): string {
  return localStorage.getItem(KEY) ?? stages[0]?.id ?? "";
}

export function knownStages(): Stage[] {
  return stages;
}

export function onStageChange(listener: (stage: string) => void): () => void {
  changeListeners.add(listener);
  return () => changeListeners.delete(listener);
}

function setStage(id: string): void {
  localStorage.setItem(KEY, id);
  changeListeners.forEach((listener) => listener(id));
}

export async function refreshStages(): Promise<Stage[]> {
  stages = (await get<Listing<Stage>>("/api/stages")).data;
  return stages;
}

/** The running run on ``stage``, if any. */
export async function runningRun(stage: string): Promise<Run | undefined> {
  const known = stages.find((s) => s.id === stage)?.running_run;
  if (known) {
    const run = await get<Run>(`/api/runs/${encodeURIComponent(known)}`);
    if (run.status === "running") return run;
  }
  const runs = await get<Listing<Run>>(`/api/runs?stage=${encodeURIComponent(stage)}&status=running`);
  return runs.data.find((run) => run.stage === stage && run.status === "running");
}

export function mountStagebar(root: HTMLElement, banner: HTMLElement): void {
  const picker = h("select", { id: "current-stage", "aria-label": "stage" });
  const stop = h("button", { id: "stop", class: "stop", title: "Halt this stage: safe state now; its run ends aborted" }, "■ STOP");
  const state = h("span", { id: "stage-state", class: "muted" });
  const readout = h("span", { id: "stage-position", class: "readout muted", title: "measured position, between runs" });
  const problem = errorBox();
  root.append(h("label", {}, "Stage ", picker), state, readout, stop);
  banner.append(problem);

  const render = () => {
    const chosen = currentStage();
    picker.replaceChildren(...stages.map((s) => h("option", { value: s.id, selected: s.id === chosen }, s.id)));
    if (!stages.length) picker.append(h("option", { value: "" }, "no stage online"));
    const stage = stages.find((s) => s.id === chosen);
    state.textContent = stage ? (stage.busy ? "busy" : "idle") : "";
  };
  picker.addEventListener("change", () => { setStage(picker.value); render(); });

  stop.addEventListener("click", async () => {
    showError(problem, null);
    const stage = currentStage();
    try {
      const halted = await post<{ stage: string; run: string | null }>(`/api/stages/${stage}/halt`);
      state.textContent = halted.run ? `halted ${stage}: aborting ${halted.run}` : `nothing is running on ${stage}; it is at its safe state`;
    } catch (error) {
      showError(problem, error);
    }
  });

  const load = async () => {
    try {
      await refreshStages();
      showError(problem, null);
    } catch (error) {
      showError(problem, error);
    }
    render();
  };
  onRunChange(() => void load());
  void load();
  window.setInterval(() => void load(), 10_000);

  const readPosition = async () => {
    const chosen = currentStage();
    if (!chosen || document.hidden) return;
    try {
      const stage = await get<Stage>(`/api/stages/${encodeURIComponent(chosen)}`);
      const position = stage.position ?? {};
      const axes = Object.keys(position);
      readout.textContent = axes.length
        ? axes.map((axis) => `${axis} ${num(position[axis], 5)} µm`).join(" · ")
        : stage.state === "running" ? "position: in a run" : "";
      readout.dataset.axes = axes.join(",");
      readout.dataset.stage = chosen;
    } catch {
      readout.textContent = ""; // the stage list above says when a stage is away
    }
  };
  void readPosition();
  window.setInterval(() => void readPosition(), READOUT_MS);
}
