// The backend's registries (GET /api/registry): identification methods, hysteresis families,
// controller types with the model kinds they need and their starting parameters. Forms offer
// these rather than copies of them.

import { get } from "./api";
import type { Registry } from "./types";

let cached: Promise<Registry> | null = null;

export function loadRegistry(): Promise<Registry> {
  cached ??= get<Registry>("/api/registry").catch((error) => {
    cached = null; // try again on the next page
    throw error;
  });
  return cached;
}
