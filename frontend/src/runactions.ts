// What a person can do to a run, shared by the runs table and the run view.

import { post } from "./api";
import { h } from "./dom";
import { TERMINAL, type Run } from "./types";

/** Abort after a confirmation; resolves to the updated run, or null when the person said no. */
export async function abortRun(run: Run): Promise<Run | null> {
  if (!window.confirm(`Abort run ${run.id} (${run.kind} on ${run.stage})?`)) return null;
  return post<Run>(`/api/runs/${run.id}/abort`);
}

/** The state to show when ``incoming`` arrives: a run that ended never goes back to running.

An abort's answer can arrive after the event of the end it caused (the run ends while the
backend is still answering), so the later message is not always the newer state. */
export function latest(current: Run | undefined, incoming: Run): Run {
  if (current && current.id === incoming.id && TERMINAL.includes(current.status) && !TERMINAL.includes(incoming.status)) {
    return current;
  }
  return incoming;
}

/** Submit the run's spec again and show the new run. */
export async function rerun(run: Run): Promise<void> {
  const created = await post<Run>("/api/runs", run.spec);
  location.hash = `#/runs/${created.id}`;
}

/** Abort (while it is not finished), re-run, and the log download link. */
export function runButtons(run: Run, onError: (error: unknown) => void, onChange: (run: Run) => void): HTMLElement[] {
  const finished = TERMINAL.includes(run.status);
  const buttons: HTMLElement[] = [];
  if (!finished) {
    buttons.push(h("button", { class: "danger", "data-action": "abort", onclick: () => {
      abortRun(run).then((updated) => updated && onChange(updated), onError);
    } }, "Abort"));
  }
  buttons.push(h("button", { "data-action": "rerun", onclick: () => { rerun(run).catch(onError); } }, "Re-run"));
  if (run.log || finished) {
    buttons.push(h("a", { class: "button", "data-action": "log", href: `/api/runs/${run.id}/log`, download: `${run.id}.mcap` }, "Download log"));
  }
  return buttons;
}
