// Shapes of the backend's replies. Those the backend declares in its OpenAPI document are the
// generated types (src/generated/api.d.ts, from frontend/openapi.json: `npm run generate`,
// run by the build; tests/unit/test_console_types.py fails when they drift from the backend);
// the rest (signal schemas, live messages) are written here.

import type { components } from "./generated/api";

type Schemas = components["schemas"];

export interface FieldError {
  field: string;
  message: string;
  limit?: number | string | null;
}

export interface ErrorBody {
  error: { code: string; message: string; fields: FieldError[] };
}

export interface Health {
  status: "ok";
  version: string;
  bus: { mode: string; endpoint: string };
  /** URL of the viser panels, when the backend serves them. */
  panels_url?: string | null;
}

export type StageAxis = Schemas["AxisInfo"];
export type Stage = Schemas["StagePublic"];

export interface Listing<T> {
  data: T[];
  count: number;
}

export interface SignalSchema {
  title?: string;
  description?: string;
  type: "object";
  properties: Record<string, ParamSchema>;
  required?: string[];
  "x-quantity"?: "command" | "reference";
  "x-unit"?: string;
}

export interface ParamSchema {
  type?: "number" | "integer" | "string" | "boolean";
  title?: string;
  description?: string;
  default?: unknown;
  minimum?: number;
  maximum?: number;
  exclusiveMinimum?: number;
  exclusiveMaximum?: number;
  enum?: unknown[];
}

export interface SignalSpec {
  type: string;
  params: Record<string, unknown>;
}

export interface Preview {
  type: string;
  quantity: string;
  unit: string;
  fs: number;
  n_samples: number;
  decimation: number;
  /** Every ``decimation``-th sample (docs/rest.md). */
  samples: number[];
  min?: number;
  max?: number;
  value_range?: [number, number];
  warnings: string[];
}

export type RunStatus = Run["status"];
export const TERMINAL: RunStatus[] = ["succeeded", "failed", "aborted", "interrupted"];

export type Run = Schemas["RunPublic"];
export type RunData = Schemas["RunData"];
/** POST /api/runs and POST /api/runs/check reply with these, not with the whole run. */
export type RunAccepted = Schemas["RunAccepted"];
export type RunCheck = Schemas["RunCheck"];
export type Model = Schemas["ModelPublic"];
export type Registry = Schemas["RegistryPublic"];

export interface Dataset {
  id: string;
  samples: number;
  fs: number;
  name: string;
  source?: string | null;
  meta?: Record<string, unknown>;
}

/** Messages of the WebSockets /api/runs/{id}/live and /api/events. */
export type LiveMessage =
  | { type: "state"; run: Run }
  | { type: "progress"; progress: number; message?: string }
  | { type: "samples"; k0: number; decimation: number; fs: number; columns: Record<string, (number | null)[]> }
  | { type: "error"; error: { code: string; message: string } };
