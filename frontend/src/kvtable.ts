// Any JSON value as tables a person can read: an object as key/value rows (nested objects as
// nested tables), a list of objects as a table with a column per key, a list of numbers as
// one line. Used for what the backend writes without the console knowing its keys (a model's
// procedure provenance) and for a compound controller's certificate (with its units).

import { h, num } from "./dom";

export function kvTable(value: unknown, attrs: Record<string, string> = {}): HTMLElement {
  if (Array.isArray(value)) {
    if (value.length && value.every((v) => v && typeof v === "object" && !Array.isArray(v))) {
      const keys = [...new Set(value.flatMap((v) => Object.keys(v as object)))];
      return h("table", { class: "kv compact", ...attrs },
        h("thead", {}, h("tr", {}, ...keys.map((k) => h("th", {}, k)))),
        h("tbody", {}, ...value.map((v) => h("tr", {}, ...keys.map((k) => h("td", {}, cell((v as Record<string, unknown>)[k])))))));
    }
    return h("span", attrs, value.map((v) => (typeof v === "number" ? num(v) : JSON.stringify(v))).join(", "));
  }
  if (value && typeof value === "object") {
    return h("table", { class: "kv", ...attrs }, h("tbody", {}, ...Object.entries(value as Record<string, unknown>).map(([k, v]) =>
      h("tr", { "data-key": k }, h("th", {}, k), h("td", {}, cell(v))))));
  }
  return h("span", attrs, cell(value) as string);
}

function cell(value: unknown): Node | string {
  if (value && typeof value === "object") return kvTable(value);
  if (typeof value === "number") return num(value);
  if (value === null || value === undefined) return "—";
  return String(value);
}

/**
 * The units of Theorem 1's quantities (piezolab/control/certificate.py): X is the state
 * [∫e, e, ė] in the units the certificate names (e.g. µm·ms, µm, µm/ms), u in V.
 */
const CERTIFICATE_UNITS: Record<string, string> = {
  epsilon: "V (bound of |H − w*ᵀφ|)",
  alpha: "V² (ε²/η)",
  bound: "‖X‖",
  max_norm_X: "‖X‖",
  max_norm_X_last_pass: "‖X‖",
  replay_max_diff_v: "V",
  gamma: "λmin(M) − η λmax(N)",
  eta: "(free parameter of Theorem 1)",
  informative: "smallest radius within 10× the observed error",
  below_stroke: "bound below the 50 µm stroke",
  radius_min: "µm (minimised over the norm's time unit)",
  radius_min_time_unit_s: "s",
  radius_over_error: "radius / observed max error",
  observed_max_err_um: "µm",
  inside_bound: "‖X‖ ≤ bound after the first 10 ms",
};

/** A compound run's certificate as a table: quantity, value, unit; the texts below it. */
export function certificateTable(certificate: Record<string, unknown>, axis: string): HTMLElement {
  const texts = ["units", "explanation", "epsilon_source", "state_source"];
  const rows = Object.entries(certificate).filter(([k]) => !texts.includes(k));
  return h("div", { class: "certificate", "data-axis": axis },
    h("h3", {}, `Theorem 1 certificate, axis ${axis}`),
    h("table", { class: "metrics", id: `certificate-${axis}` },
      h("thead", {}, h("tr", {}, h("th", {}, "quantity"), h("th", {}, "value"), h("th", {}, "unit"))),
      h("tbody", {}, ...rows.map(([k, v]) => h("tr", { "data-key": k }, h("td", {}, k),
        h("td", {}, typeof v === "boolean" ? (v ? "yes" : "no") : cell(v)), h("td", {}, CERTIFICATE_UNITS[k] ?? ""))))),
    ...texts.filter((k) => certificate[k]).map((k) => h("p", { class: "muted small" }, `${k}: ${String(certificate[k])}`)));
}

/** The IMC filter a run chose on its model (``"a_f": "tuned"``): every candidate's score, the chosen one marked. */
export function filterChoiceTable(choice: Record<string, unknown>, axis: string): HTMLElement {
  const candidates = (Array.isArray(choice.candidates) ? choice.candidates : []) as Record<string, unknown>[];
  const chosen = (c: Record<string, unknown>) => c.a_f === choice.a_f && c.n === choice.n;
  return h("div", { class: "imc-filter", "data-axis": axis },
    h("h3", {}, `IMC filter chosen on the model, axis ${axis}: a_F ${num(choice.a_f)}, n ${String(choice.n)}`),
    h("table", { class: "metrics", id: `imc-filter-${axis}` },
      h("thead", {}, h("tr", {}, h("th", {}, "a_F"), h("th", {}, "n"), h("th", {}, "worst max |r − y| on the model (µm)"),
        h("th", {}, ""))),
      h("tbody", {}, ...candidates.map((c) => h("tr", chosen(c) ? { class: "chosen" } : {},
        h("td", {}, num(c.a_f)), h("td", {}, String(c.n)), h("td", {}, cell(c.worst_max_err_um)),
        h("td", {}, chosen(c) ? "chosen" : ""))))),
    h("p", { class: "muted small" }, `measurement noise σ ${num(choice.noise_um)} µm (the model's identification ` +
      `record); ${String(choice.by ?? "")}`));
}
