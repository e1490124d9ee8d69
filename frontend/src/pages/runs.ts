// Runs: every run with its status, progress, stage, kind, start time and duration; abort
// (after a confirmation), re-run (the same spec again), download the log. Rows change as
// /api/events reports changes, without a reload.

import { get } from "../api";
import { badge, duration, errorBox, h, progressBar, showError, time } from "../dom";
import { onRunChange } from "../events";
import { latest, runButtons } from "../runactions";
import type { Listing, Run } from "../types";

export async function renderRuns(root: HTMLElement): Promise<() => void> {
  const problem = errorBox();
  const body = h("tbody", { id: "runs-body" });
  const filter = h("select", { id: "runs-filter" },
    ...["all", "queued", "running", "succeeded", "failed", "aborted", "interrupted"].map((s) => h("option", { value: s }, s)));
  root.append(
    h("h1", {}, "Runs"),
    h("div", { class: "row" }, h("label", {}, "status ", filter),
      h("a", { class: "button", href: "#/launch/identification" }, "New identification run"),
      h("a", { class: "button", href: "#/launch/tracking" }, "New tracking run")),
    problem,
    h("table", { id: "runs", class: "runs" },
      h("thead", {}, h("tr", {}, ...["run", "status", "progress", "stage", "kind", "started", "duration", ""].map((t) => h("th", {}, t)))),
      body));

  const runs = new Map<string, Run>();

  const row = (run: Run) => {
    return h("tr", { "data-run": run.id, "data-status": run.status },
      h("td", {}, h("a", { href: `#/runs/${run.id}` }, run.name || run.id), h("div", { class: "muted small" }, run.id)),
      h("td", {}, badge(run.status), run.reason ? h("div", { class: "muted small" }, run.reason) : null),
      h("td", {}, progressBar(run.progress), h("div", { class: "muted small" }, run.message ?? "")),
      h("td", {}, run.stage),
      h("td", {}, run.kind),
      h("td", {}, time(run.started ?? null)),
      h("td", { "data-started": run.started ?? "", "data-finished": run.finished ?? "" },
        run.started ? duration(run.started, run.finished ?? null) : "—"),
      h("td", { class: "actions" }, ...runButtons(run, (error) => showError(problem, error), (updated) => {
        runs.set(updated.id, latest(runs.get(updated.id), updated));
        render();
      })));
  };

  const render = () => {
    const shown = [...runs.values()]
      .filter((run) => filter.value === "all" || run.status === filter.value)
      .sort((a, b) => b.created - a.created);
    body.replaceChildren(...shown.map(row));
    if (!shown.length) body.append(h("tr", {}, h("td", { colspan: 8, class: "muted" }, "no runs")));
  };

  const load = async () => {
    try {
      const listing = await get<Listing<Run>>("/api/runs");
      runs.clear();
      listing.data.forEach((run) => runs.set(run.id, run));
      showError(problem, null);
    } catch (error) {
      showError(problem, error);
    }
    render();
  };

  filter.addEventListener("change", render);
  const unsubscribe = onRunChange((run) => {
    runs.set(run.id, latest(runs.get(run.id), run));
    render();
  });
  // The duration of running runs ticks once a second (only that cell: the buttons stay put).
  const ticker = window.setInterval(() => {
    body.querySelectorAll<HTMLElement>('td[data-started]:not([data-started=""])[data-finished=""]').forEach((cell) => {
      cell.textContent = duration(Number(cell.dataset.started), null);
    });
  }, 1000);
  await load();
  return () => {
    unsubscribe();
    window.clearInterval(ticker);
  };
}
