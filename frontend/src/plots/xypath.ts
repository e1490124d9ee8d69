// Decimation of an XY path for display, along the path (piezolab/decimation.py does the same
// for a finished record): a point is kept once the path is ``tol`` away from the last kept
// point, so every dropped point lies within ``tol`` of a drawn segment — no chord cuts a
// corner the stage went round, as striding a fast path does. ``tol`` grows until the points fit.

import type { Column } from "./decimate";

export interface Path {
  xs: number[];
  ys: number[];
}

/** The finite points of (x, y), at most ``maxPoints`` of them; a NaN breaks the path (NaN kept). */
export function decimatePath(x: Column, y: Column, maxPoints: number): Path {
  const n = Math.min(x.length, y.length);
  let length = 0;
  for (let i = 1; i < n; i++) {
    const d = Math.hypot((x[i] as number) - (x[i - 1] as number), (y[i] as number) - (y[i - 1] as number));
    if (Number.isFinite(d)) length += d;
  }
  let tol = n <= maxPoints ? 0 : Math.max(length / maxPoints, 1e-12);
  for (;;) {
    const path = radial(x, y, n, tol);
    if (path.xs.length <= maxPoints || tol === 0) return path;
    tol *= 1.3;
  }
}

function radial(x: Column, y: Column, n: number, tol: number): Path {
  const xs: number[] = [], ys: number[] = [];
  let lx = NaN, ly = NaN;
  const tol2 = tol * tol;
  for (let i = 0; i < n; i++) {
    const px = x[i], py = y[i];
    if (px === null || py === null || !Number.isFinite(px) || !Number.isFinite(py)) {
      if (xs.length && Number.isFinite(xs[xs.length - 1])) { xs.push(NaN); ys.push(NaN); }
      lx = NaN; ly = NaN;
      continue;
    }
    const last = i === n - 1;
    if (!Number.isFinite(lx) || last || (px - lx) ** 2 + (py - ly) ** 2 >= tol2) {
      xs.push(px); ys.push(py);
      lx = px; ly = py;
    }
  }
  return { xs, ys };
}
