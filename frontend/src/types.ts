// Shapes of the backend's replies (docs/rest.md). Only the fields the console reads.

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

export interface StageAxis {
  name: string;
  input_range: [number, number];
  output_range: [number, number];
  sensor_range?: [number, number];
  input_unit?: string;
  output_unit?: string;
}

export interface Stage {
  id: string;
  online: boolean;
  busy: boolean;
  simulated: boolean;
  plant?: string;
  sample_rate: number;
  axes: StageAxis[];
  max_samples?: number;
  watchdog_ms?: number;
  capabilities?: string[];
  controllers?: string[];
  /** The stage's own state: idle, running, fault (its safe state after a NaN or a watchdog). */
  state?: string;
  owner?: string | null;
  /** The run of this backend running on the stage, and the ones waiting for it. */
  running_run?: string | null;
  queue?: string[];
  /** Measured position per axis (µm) while idle; the last command applied per axis (V). */
  position?: Record<string, number>;
  last_applied?: Record<string, number>;
}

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

export type RunStatus = "queued" | "running" | "succeeded" | "failed" | "aborted" | "interrupted";
export const TERMINAL: RunStatus[] = ["succeeded", "failed", "aborted", "interrupted"];

export interface Run {
  id: string;
  kind: "identification" | "tracking";
  stage: string;
  name: string;
  status: RunStatus;
  progress: number;
  message?: string;
  reason?: string | null;
  metrics?: Record<string, unknown> | null;
  models?: Record<string, Record<string, string>> | null;
  datasets?: Record<string, Record<string, unknown>> | null;
  spec: Record<string, unknown>;
  batch?: string | null;
  created: number;
  started?: number | null;
  finished?: number | null;
  samples?: number;
  log?: string | null;
  /** Identification runs: per axis, role -> [first, end) sample of the record in the log. */
  records?: Record<string, Record<string, [number, number]>> | null;
  summary?: Record<string, unknown> | null;
}

export interface RunData {
  fs: number;
  n_samples: number;
  decimation: number;
  k: number[];
  columns: Record<string, (number | null)[]>;
  /** False for a log still being written or torn by a crash. */
  complete: boolean;
  /** The range returned: samples start … end (exclusive) of the log (?start=&end=). */
  start?: number;
  end?: number;
  /** stride, envelope (min and max per bucket) or path (along an XY path). */
  mode?: string;
}

/** POST /api/runs and POST /api/runs/check reply with these, not with the whole run. */
export interface RunAccepted {
  id: string;
  status: RunStatus;
}

export interface Model {
  id: string;
  method: string | null;
  status: "queued" | "running" | "ready" | "failed";
  progress?: number;
  error?: string | null;
  metrics?: Record<string, number> | null;
  model?: Record<string, unknown> | null;
  /** Where it came from (null when unknown, e.g. a model of uploaded CSV records). */
  stage?: string | null;
  axis?: string | null;
  plant?: string | null;
  source_run?: string | null;
  family?: string | null;
  records?: { role: string; dataset: string }[];
  created?: number | null;
  name?: string;
  /** The identification procedure's provenance (options, records, selection, …), shown as it is. */
  procedure?: Record<string, unknown> | null;
}

export interface Registry {
  methods: { name: string; default: boolean }[];
  families: string[];
  controllers: Record<string, { models: string[]; model_required: boolean; defaults: Record<string, unknown>; description: string }>;
}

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
