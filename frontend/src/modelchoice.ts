// Which models a tracking form may offer for one axis: ready models of a method the
// controller can use, identified on the chosen stage and axis. Models of another stage or
// axis ("foreign": their dynamics are another axis') are offered only when the person asks
// for them, and then carry a warning (the backend refuses them unless the spec says
// "allow_foreign_model": true).

import { num } from "./dom";
import type { Model } from "./types";

export interface ModelOption {
  model: Model;
  foreign: boolean;
  label: string;
}

export function isForeign(model: Model, stage: string, axis: string): boolean {
  return (model.stage != null && model.stage !== stage) || (model.axis != null && model.axis !== axis);
}

export function origin(model: Model): string {
  return model.stage || model.axis ? `${model.stage ?? "?"}/${model.axis ?? "?"}` : "origin unknown";
}

export function modelLabel(model: Model): string {
  const fit = model.metrics?.fit_pct;
  return [model.name || model.method || "?", model.method, model.family ? `family ${model.family}` : "",
    origin(model), fit !== undefined ? `fit ${num(fit)} %` : "", model.id.slice(0, 12)].filter(Boolean).join(" · ");
}

/** Own models first, then the foreign ones when ``withForeign``. */
export function modelOptions(models: Model[], stage: string, axis: string, methods: string[],
  withForeign: boolean): ModelOption[] {
  const usable = models
    .filter((m) => m.status === "ready" && (!methods.length || methods.includes(m.method ?? "")))
    // The controller's preferred kind first (the registry's order: a sandwich before a
    // Hammerstein model for IMC), the newest first within a kind.
    .sort((a, b) => methods.indexOf(a.method ?? "") - methods.indexOf(b.method ?? "") || (b.created ?? 0) - (a.created ?? 0));
  const options = usable.map((model) => ({ model, foreign: isForeign(model, stage, axis), label: modelLabel(model) }));
  return [...options.filter((o) => !o.foreign), ...(withForeign ? options.filter((o) => o.foreign) : [])];
}
