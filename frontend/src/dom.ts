// Small DOM helpers: build elements, show errors, format numbers and times.

import { asApiError } from "./api";

type Child = Node | string | number | null | undefined | false;
type Attrs = Record<string, string | number | boolean | null | undefined | EventListener>;

/** h("button", {class: "x", onclick: f}, "label") */
export function h<K extends keyof HTMLElementTagNameMap>(tag: K, attrs: Attrs = {}, ...children: Child[]): HTMLElementTagNameMap[K] {
  const element = document.createElement(tag);
  for (const [name, value] of Object.entries(attrs)) {
    if (value === null || value === undefined || value === false) continue;
    if (name.startsWith("on") && typeof value === "function") {
      element.addEventListener(name.slice(2), value as EventListener);
    } else if (value === true) {
      element.setAttribute(name, "");
    } else {
      element.setAttribute(name, String(value));
    }
  }
  append(element, ...children);
  return element;
}

export function append(parent: Element, ...children: Child[]): void {
  for (const child of children) {
    if (child === null || child === undefined || child === false) continue;
    parent.append(child instanceof Node ? child : String(child));
  }
}

export function clear(element: Element): void {
  element.replaceChildren();
}

/**
 * Show an error in ``box``: the backend's message, and each field error that no input
 * claimed (field: message (limit)). ``box`` stays empty when ``error`` is null.
 */
export function showError(box: Element, error: unknown, unclaimed?: { field: string; message: string; limit?: unknown }[]): void {
  clear(box);
  if (error === null || error === undefined) {
    box.classList.remove("visible");
    return;
  }
  const e = asApiError(error);
  const fields = unclaimed ?? e.fields;
  box.classList.add("visible");
  append(box,
    h("strong", {}, e.status ? `${e.status} ${e.code}` : e.code), ": ", e.message,
    fields.length ? h("ul", {}, ...fields.map((f) =>
      h("li", {}, h("code", {}, f.field), ` ${f.message}`, f.limit !== null && f.limit !== undefined ? ` (limit ${f.limit})` : ""))) : null);
}

export function errorBox(): HTMLDivElement {
  return h("div", { class: "error", role: "alert" });
}

/** A number with ``digits`` significant digits, or "—" for missing values. */
export function num(value: unknown, digits = 4): string {
  if (typeof value !== "number") return value === null || value === undefined ? "—" : String(value);
  if (!Number.isFinite(value)) return String(value);
  if (value !== 0 && (Math.abs(value) >= 1e6 || Math.abs(value) < 1e-3)) return value.toExponential(digits - 1);
  return Number(value.toPrecision(digits)).toString();
}

export function time(seconds: number | null | undefined): string {
  if (!seconds) return "—";
  const date = new Date(seconds * 1000);
  return date.toLocaleString(undefined, { hour12: false });
}

export function duration(start: number | null | undefined, end: number | null | undefined): string {
  if (!start) return "—";
  const s = (end ?? Date.now() / 1000) - start;
  if (s < 60) return `${s.toFixed(1)} s`;
  const m = Math.floor(s / 60);
  return `${m} min ${Math.round(s - 60 * m)} s`;
}

export function badge(status: string): HTMLSpanElement {
  return h("span", { class: `badge status-${status}`, "data-status": status }, status);
}

export function progressBar(fraction: number): HTMLDivElement {
  const pct = Math.max(0, Math.min(1, fraction || 0)) * 100;
  const bar = h("div", { class: "progress", role: "progressbar", "aria-valuenow": pct.toFixed(0), "aria-valuemin": 0, "aria-valuemax": 100 });
  bar.append(h("div", { class: "fill", style: `width: ${pct.toFixed(1)}%` }));
  return bar;
}

/** A <select> with ``options`` (value, label); the first is selected unless ``selected`` names another. */
export function select(name: string, options: [string, string][], selected?: string): HTMLSelectElement {
  const element = h("select", { name, id: name });
  for (const [value, label] of options) {
    element.append(h("option", { value, selected: value === selected }, label));
  }
  return element;
}

/** A table with a header row and rows of cells. */
export function table(headers: string[], rows: Child[][], attrs: Attrs = {}): HTMLTableElement {
  return h("table", attrs,
    h("thead", {}, h("tr", {}, ...headers.map((title) => h("th", {}, title)))),
    h("tbody", {}, ...rows.map((cells) => h("tr", {}, ...cells.map((cell) => h("td", {}, cell))))));
}

/** Call ``fn`` ``ms`` after the last call (the preview's "as you type"). */
export function debounce<A extends unknown[]>(fn: (...args: A) => void, ms: number): (...args: A) => void {
  let timer: number | undefined;
  return (...args: A) => {
    window.clearTimeout(timer);
    timer = window.setTimeout(() => fn(...args), ms);
  };
}

/**
 * Put each field error next to the input that claims it: an element with
 * ``data-fields="axes.x.initial_offset_um axes.y.initial_offset_um"`` claims those paths
 * and the paths under them (the longest claim wins), and shows the messages in its
 * ``.field-error`` sibling.
 * Returns the errors nothing claimed (to be listed in the form's error box).
 */
export function claimFieldErrors(form: Element, fields: { field: string; message: string; limit?: unknown }[]) {
  const claimers = [...form.querySelectorAll<HTMLElement>("[data-fields]")];
  for (const element of claimers) {
    element.classList.remove("invalid");
    const slot = element.parentElement?.querySelector(".field-error");
    if (slot) slot.textContent = "";
  }
  const unclaimed = [];
  for (const field of fields) {
    // The most specific claim wins: "axes.x.initial_offset_um" before "axes".
    let owner: HTMLElement | undefined;
    let best = -1;
    for (const element of claimers) {
      for (const path of (element.dataset.fields ?? "").split(" ")) {
        if ((field.field === path || field.field.startsWith(`${path}.`)) && path.length > best) {
          owner = element;
          best = path.length;
        }
      }
    }
    const slot = owner?.parentElement?.querySelector(".field-error");
    if (!owner || !slot) {
      unclaimed.push(field);
      continue;
    }
    owner.classList.add("invalid");
    const limit = field.limit !== null && field.limit !== undefined ? ` (limit ${field.limit})` : "";
    slot.textContent = `${slot.textContent ? slot.textContent + "; " : ""}${field.field}: ${field.message}${limit}`;
  }
  return unclaimed;
}
