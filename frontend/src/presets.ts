// Signal presets, kept in the browser's localStorage: name -> {type, params}.

import type { SignalSpec } from "./types";

const KEY = "piezolab.signal-presets";

export function loadPresets(): Record<string, SignalSpec> {
  try {
    const stored = JSON.parse(localStorage.getItem(KEY) ?? "{}");
    return stored && typeof stored === "object" ? stored : {};
  } catch {
    return {};
  }
}

export function savePreset(name: string, spec: SignalSpec): void {
  const presets = loadPresets();
  presets[name] = spec;
  localStorage.setItem(KEY, JSON.stringify(presets));
}

export function deletePreset(name: string): void {
  const presets = loadPresets();
  delete presets[name];
  localStorage.setItem(KEY, JSON.stringify(presets));
}

/** A draft handed from one page to another (the signal designer to the tracking form). */
const DRAFT = "piezolab.draft";

export function setDraft(draft: Record<string, unknown>): void {
  sessionStorage.setItem(DRAFT, JSON.stringify(draft));
}

export function takeDraft(): Record<string, unknown> | null {
  const raw = sessionStorage.getItem(DRAFT);
  sessionStorage.removeItem(DRAFT);
  try {
    return raw ? JSON.parse(raw) : null;
  } catch {
    return null;
  }
}
