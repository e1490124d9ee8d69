// Axis labels that stay true at every zoom, and ordinals for "every 2nd sample".
//
// uPlot places ticks at round steps (1, 2, 5 × 10^k) but formats them with a fixed number of
// decimals, so a zoom into 1 ms of a record labelled every tick "0.003". Here the decimals
// follow the step: enough to tell two neighbouring ticks apart, no more.

/** Labels for tick values ``splits`` (evenly spaced): as many decimals as their spacing needs. */
export function tickLabels(splits: number[]): string[] {
  if (splits.length < 2) return splits.map((v) => trim(v.toPrecision(6)));
  const step = Math.abs(splits[1] - splits[0]);
  const scale = Math.max(...splits.map((v) => Math.abs(v)));
  if (!(step > 0) || !Number.isFinite(step)) return splits.map((v) => trim(v.toPrecision(6)));
  if (scale >= 1e6 || scale < 1e-4) {
    // Exponent form: enough significant digits for the step relative to the values.
    const digits = Math.min(15, Math.max(1, Math.ceil(Math.log10(scale / step) + 1e-9) + 1));
    return splits.map((v) => (v === 0 ? "0" : v.toExponential(digits - 1)));
  }
  const decimals = Math.min(15, Math.max(0, -Math.floor(Math.log10(step) + 1e-9)));
  // A step of 2.5 × 10^k needs one decimal more than 10^k.
  const needsMore = Math.abs(step / Math.pow(10, -decimals) - Math.round(step / Math.pow(10, -decimals))) > 1e-6;
  return splits.map((v) => {
    const text = v.toFixed(Math.min(15, decimals + (needsMore ? 1 : 0)));
    return text === "-0" || /^-0\.0*$/.test(text) ? text.slice(1) : text;
  });
}

function trim(text: string): string {
  return text.includes("e") ? text : text.replace(/(\.\d*?)0+$/, "$1").replace(/\.$/, "");
}

/** 1st, 2nd, 3rd, 4th, 11th, 12th, 13th, 21st, 22nd, 101st, 111th … */
export function ordinal(n: number): string {
  const tens = Math.abs(n) % 100, ones = Math.abs(n) % 10;
  const suffix = tens >= 11 && tens <= 13 ? "th" : ones === 1 ? "st" : ones === 2 ? "nd" : ones === 3 ? "rd" : "th";
  return `${n}${suffix}`;
}

/** "every sample", "every 2nd sample", …: what a decimation of ``n`` shows. */
export function everyNth(n: number): string {
  return n <= 1 ? "every sample" : `every ${ordinal(n)} sample`;
}

/**
 * The y range of a plot: the data's, padded by 5 %; a flat line gets ±1 around it (±|v|/10
 * when larger), and a plot with no finite sample a small range around 0 rather than uPlot's
 * 0–100 (a y command axis without a y command was drawn 0–100 V).
 */
export function paddedRange(min: number | null, max: number | null): [number, number] {
  if (min === null || max === null || !Number.isFinite(min) || !Number.isFinite(max)) return [-1, 1];
  if (max - min <= 0) {
    const half = Math.max(1e-9, Math.abs(min) / 10 || 1);
    return [min - half, max + half];
  }
  const pad = (max - min) * 0.05;
  return [min - pad, max + pad];
}
