// Decimation for display only: the log and the backend keep every sample.
//
// A plot a few hundred pixels wide cannot show more than about two points per pixel, so
// long records are cut into buckets and each bucket keeps its minimum and its maximum
// (in the order they occur). Peaks survive, which plain striding would drop; each
// series keeps its own extremes at two shared x positions (the bucket's first and
// middle sample), which moves a point by at most half a bucket — under a pixel.

export type Column = ArrayLike<number | null>;

export interface Decimated {
  x: number[];
  ys: (number | null)[][];
}

export function decimateForDisplay(x: ArrayLike<number>, ys: Column[], maxPoints: number): Decimated {
  const n = x.length;
  if (n <= maxPoints) {
    return { x: Array.from(x), ys: ys.map((y) => Array.from(y)) };
  }
  const buckets = Math.max(1, Math.floor(maxPoints / 2));
  const size = n / buckets;
  const outX: number[] = [];
  const outYs: (number | null)[][] = ys.map(() => []);
  for (let b = 0; b < buckets; b++) {
    const start = Math.floor(b * size);
    const end = Math.min(n, Math.floor((b + 1) * size));
    if (end <= start) continue;
    outX.push(x[start], x[Math.min(end - 1, start + Math.floor((end - start) / 2))]);
    ys.forEach((y, s) => {
      let lo = Infinity, hi = -Infinity, iLo = -1, iHi = -1;
      for (let i = start; i < end; i++) {
        const v = y[i];
        if (v === null || !Number.isFinite(v)) continue;
        if (v < lo) { lo = v; iLo = i; }
        if (v > hi) { hi = v; iHi = i; }
      }
      if (iLo < 0) {
        outYs[s].push(null, null);
      } else if (iLo <= iHi) {
        outYs[s].push(lo, hi);
      } else {
        outYs[s].push(hi, lo);
      }
    });
  }
  return { x: outX, ys: outYs };
}
