// The samples of a run as they arrive over /api/runs/{id}/live, kept aligned by sample
// index k. The socket already sends at most ~2000 samples/s per column; this buffer
// keeps at most MAX_POINTS of them (halving its own density when full), for display only.

import type { RunData } from "./types";

const MAX_POINTS = 200_000;

export class LiveBuffer {
  fs = 0;
  k: number[] = [];
  columns = new Map<string, (number | null)[]>();
  /** Samples received over the socket (before any halving). */
  received = 0;

  append(k0: number, decimation: number, fs: number, columns: Record<string, (number | null)[]>): void {
    this.fs = fs;
    const n = Math.max(0, ...Object.values(columns).map((values) => values.length));
    const before = this.k.length;
    for (let i = 0; i < n; i++) this.k.push(k0 + i * decimation);
    for (const [name, values] of Object.entries(columns)) {
      let column = this.columns.get(name);
      if (!column) {
        column = new Array(before).fill(null);
        this.columns.set(name, column);
      }
      for (let i = 0; i < n; i++) column.push(i < values.length ? values[i] : null);
    }
    for (const [name, column] of this.columns) {
      if (!(name in columns)) for (let i = 0; i < n; i++) column.push(null);
    }
    this.received += n;
    if (this.k.length > MAX_POINTS) this.halve();
  }

  /** Replace the contents with the run's record read back from its log (after it ended). */
  replace(data: RunData): void {
    this.fs = data.fs;
    this.k = data.k.slice();
    this.columns = new Map(Object.entries(data.columns).map(([name, values]) => [name, values.slice()]));
  }

  /** Time of each kept sample, s. */
  times(): number[] {
    const fs = this.fs || 1;
    return this.k.map((k) => k / fs);
  }

  column(name: string): (number | null)[] | undefined {
    return this.columns.get(name);
  }

  axes(): string[] {
    const axes = new Set<string>();
    for (const name of this.columns.keys()) axes.add(name.split(".")[0]);
    return [...axes].sort();
  }

  private halve(): void {
    const keep = (_: unknown, i: number) => i % 2 === 0;
    this.k = this.k.filter(keep);
    for (const [name, column] of this.columns) this.columns.set(name, column.filter(keep));
  }
}
