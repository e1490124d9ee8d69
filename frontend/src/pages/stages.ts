// Stages: online, busy, sample rate, the axes' ranges, the safety state and the queue, with
// a stop button per stage (aborts the run running on it).

import { post } from "../api";
import { errorBox, h, num, showError, table } from "../dom";
import { onRunChange } from "../events";
import { refreshStages, runningRun } from "../stagebar";
import type { Stage } from "../types";

function safety(stage: Stage): string {
  const parts = [stage.state ?? (stage.busy ? "busy" : "idle")];
  if (stage.owner) parts.push(`leased to ${stage.owner}`);
  const position = Object.entries(stage.position ?? {});
  if (position.length) parts.push(`at ${position.map(([axis, um]) => `${axis} ${num(um, 5)} µm`).join(", ")}`);
  return parts.join(" · ");
}

export async function renderStages(root: HTMLElement): Promise<() => void> {
  const problem = errorBox();
  const list = h("div", { id: "stages" });
  root.append(h("h1", {}, "Stages"), problem, list);

  const stop = async (stage: Stage) => {
    try {
      const run = await runningRun(stage.id);
      if (!run) throw new Error(`stage ${stage.id}: nothing is running`);
      await post(`/api/runs/${run.id}/abort`);
    } catch (error) {
      showError(problem, error);
    }
  };

  const load = async () => {
    try {
      const stages = await refreshStages();
      showError(problem, null);
      list.replaceChildren(stages.length ? table(
        ["stage", "online", "busy", "kind", "sample rate", "axes: command (V) / stroke (µm)", "safety", "running", "queue", ""],
        stages.map((stage) => [
          h("strong", {}, stage.id), stage.online ? "online" : "offline", stage.busy ? "busy" : "idle",
          stage.simulated ? `simulated ${stage.plant ?? ""}` : stage.plant ?? "hardware",
          `${num(stage.sample_rate / 1000)} kHz`,
          h("div", {}, ...stage.axes.map((axis) => h("div", {},
            `${axis.name}: ${axis.input_range[0]}…${axis.input_range[1]} V / ${axis.output_range[0]}…${axis.output_range[1]} µm`))),
          h("span", { class: "safety", "data-stage-safety": stage.id }, safety(stage)),
          stage.running_run ? h("a", { href: `#/runs/${stage.running_run}` }, stage.running_run) : "—",
          (stage.queue ?? []).length ? h("span", {}, ...(stage.queue ?? []).map((id) => h("a", { href: `#/runs/${id}` }, id, " "))) : "—",
          h("button", { class: "stop", onclick: () => void stop(stage) }, "■ stop"),
        ]), { class: "stages" }) : h("p", { class: "muted" }, "no stage answers on the bus"));
    } catch (error) {
      showError(problem, error);
    }
  };

  await load();
  const timer = window.setInterval(() => void load(), 3000);
  const unsubscribe = onRunChange(() => void load());
  return () => {
    window.clearInterval(timer);
    unsubscribe();
  };
}
