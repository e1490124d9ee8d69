// The one way the console talks to the backend. Every non-2xx reply becomes an ApiError
// carrying the backend's error body ({"error": {"code", "message", "fields"}}), so pages
// can show the message and put field messages next to their inputs.

import type { FieldError } from "./types";

export class ApiError extends Error {
  constructor(
    readonly status: number,
    readonly code: string,
    message: string,
    readonly fields: FieldError[] = [],
  ) {
    super(message);
  }
}

async function errorFrom(response: Response): Promise<ApiError> {
  const text = await response.text();
  try {
    const body = JSON.parse(text);
    if (body && body.error && typeof body.error.message === "string") {
      return new ApiError(response.status, body.error.code ?? "error", body.error.message, body.error.fields ?? []);
    }
  } catch {
    // not JSON: a proxy's or the server's own page; show its text below
  }
  return new ApiError(response.status, "http_error", `${response.status} ${response.statusText}: ${text.slice(0, 300)}`);
}

/** JSON request; resolves to the parsed reply, rejects with ApiError (or with a network error as ApiError 0). */
export async function api<T>(method: string, path: string, body?: unknown): Promise<T> {
  let response: Response;
  try {
    response = await fetch(path, {
      method,
      headers: body === undefined ? {} : { "Content-Type": "application/json" },
      body: body === undefined ? undefined : JSON.stringify(body),
    });
  } catch (error) {
    throw new ApiError(0, "network", `the backend did not answer (${(error as Error).message})`);
  }
  if (!response.ok) throw await errorFrom(response);
  return (await response.json()) as T;
}

export const get = <T>(path: string) => api<T>("GET", path);
export const post = <T>(path: string, body?: unknown) => api<T>("POST", path, body ?? {});

/** ws:// or wss:// URL of a backend WebSocket path on this page's origin. */
export function wsUrl(path: string): string {
  const scheme = location.protocol === "https:" ? "wss:" : "ws:";
  return `${scheme}//${location.host}${path}`;
}

/** Any thrown value as an ApiError, so every error is shown the same way. */
export function asApiError(error: unknown): ApiError {
  if (error instanceof ApiError) return error;
  return new ApiError(0, "client_error", error instanceof Error ? error.message : String(error));
}
