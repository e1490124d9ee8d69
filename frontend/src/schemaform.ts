// A form generated from one signal type's JSON schema (GET /api/signals/schemas), with a
// message slot next to each field for the backend's 422 field errors.

import { h } from "./dom";
import type { FieldError, ParamSchema, SignalSchema } from "./types";

export interface SchemaForm {
  element: HTMLElement;
  /**
   * The parameters that differ from their defaults, as typed: numbers where they parse,
   * the raw text otherwise (the backend says what is wrong with it).
   */
  values(): Record<string, unknown>;
  /** Put each error next to its field (paths ``params.<name>``); returns the ones no field claimed. */
  setErrors(fields: FieldError[]): FieldError[];
}

function limits(schema: ParamSchema): string {
  const parts: string[] = [];
  if (schema.minimum !== undefined) parts.push(`≥ ${schema.minimum}`);
  if (schema.exclusiveMinimum !== undefined) parts.push(`> ${schema.exclusiveMinimum}`);
  if (schema.maximum !== undefined) parts.push(`≤ ${schema.maximum}`);
  if (schema.exclusiveMaximum !== undefined) parts.push(`< ${schema.exclusiveMaximum}`);
  return parts.join(", ");
}

function parse(schema: ParamSchema, text: string): unknown {
  const trimmed = text.trim();
  if (schema.type === "boolean") return trimmed === "true";
  if (schema.type === "number" || schema.type === "integer") {
    const value = Number(trimmed);
    return trimmed !== "" && Number.isFinite(value) ? value : trimmed;
  }
  return text;
}

/**
 * ``prefix`` is the path of the parameters in the request body ("params" for a preview),
 * ``initial`` the values to start from (a preset); fields left empty take the schema's default.
 */
export function schemaForm(schema: SignalSchema, onInput: () => void, initial: Record<string, unknown> = {},
                           prefix = "params"): SchemaForm {
  const inputs = new Map<string, { input: HTMLInputElement | HTMLSelectElement; message: HTMLElement; schema: ParamSchema }>();
  const element = h("div", { class: "schema-form" });
  for (const [name, param] of Object.entries(schema.properties)) {
    const id = `${prefix}.${name}`;
    const value = name in initial ? initial[name] : param.default;
    let input: HTMLInputElement | HTMLSelectElement;
    if (param.enum) {
      input = h("select", { id, name: id, "data-field": id });
      for (const option of param.enum) input.append(h("option", { value: String(option), selected: option === value }, String(option)));
    } else if (param.type === "boolean") {
      input = h("select", { id, name: id, "data-field": id });
      for (const option of ["true", "false"]) input.append(h("option", { value: option, selected: String(value) === option }, option));
    } else {
      input = h("input", { id, name: id, "data-field": id, type: "text", inputmode: param.type === "string" ? "text" : "decimal",
                           value: value === undefined || value === null ? "" : String(value),
                           placeholder: param.default === undefined ? "" : String(param.default) });
    }
    input.addEventListener("input", onInput);
    input.addEventListener("change", onInput);
    const message = h("span", { class: "field-error", "data-error-for": id });
    const hint = [param.description, limits(param), param.type === "integer" ? "integer" : ""].filter(Boolean).join(" · ");
    element.append(h("label", { class: "field", for: id },
      h("span", { class: "name" }, param.title ?? name),
      input,
      h("small", { class: "hint" }, hint),
      message));
    inputs.set(id, { input, message, schema: param });
  }

  return {
    element,
    values() {
      const params: Record<string, unknown> = {};
      // Only what differs from the schema's default: the backend fills in the rest, and a
      // preset or a run spec then says what the person chose, not every default.
      for (const [id, { input, schema: param }] of inputs) {
        if (input.value.trim() === "") continue;
        const value = parse(param, input.value);
        if (value === param.default) continue;
        params[id.slice(prefix.length + 1)] = value;
      }
      return params;
    },
    setErrors(fields) {
      for (const { input, message } of inputs.values()) {
        message.textContent = "";
        input.classList.remove("invalid");
      }
      const unclaimed: FieldError[] = [];
      for (const field of fields) {
        const slot = inputs.get(field.field);
        if (!slot) {
          unclaimed.push(field);
          continue;
        }
        const limit = field.limit !== null && field.limit !== undefined ? ` (limit ${field.limit})` : "";
        slot.message.textContent = (slot.message.textContent ? slot.message.textContent + "; " : "") + field.message + limit;
        slot.input.classList.add("invalid");
      }
      return unclaimed;
    },
  };
}
