// The XY trajectory of a two-axis stage: y against x with equal axis scales (one µm is
// the same length on both axes, so a circle looks round), drawn on a canvas.

import type { Column } from "./decimate";
import { decimatePath } from "./xypath";

export interface XYSeries {
  label: string;
  color: string;
  dash?: number[];
  x: Column;
  y: Column;
}

const MARGIN = { left: 64, right: 12, top: 44, bottom: 40 };

/** Round tick step for a span: 1, 2 or 5 times a power of ten, about ``count`` ticks. */
function tickStep(span: number, count: number): number {
  const raw = span / Math.max(1, count);
  const power = Math.pow(10, Math.floor(Math.log10(raw)));
  const m = raw / power;
  return (m < 1.5 ? 1 : m < 3.5 ? 2 : m < 7.5 ? 5 : 10) * power;
}

export class XYPlot {
  readonly element: HTMLDivElement;
  private canvas: HTMLCanvasElement;
  private series: XYSeries[] = [];
  private observer: ResizeObserver;
  pointsDrawn = 0;

  constructor(container: HTMLElement, readonly title: string, private readonly size = 360) {
    this.element = document.createElement("div");
    this.element.className = "plot xy";
    this.element.dataset.plot = title;
    this.canvas = document.createElement("canvas");
    this.element.append(this.canvas);
    container.append(this.element);
    this.observer = new ResizeObserver(() => this.draw());
    this.observer.observe(this.element);
  }

  setData(series: XYSeries[]): void {
    this.series = series;
    this.draw();
  }

  destroy(): void {
    this.observer.disconnect();
    this.element.remove();
  }

  private draw(): void {
    const width = Math.min(Math.max(260, this.element.clientWidth || this.size), 640);
    const height = Math.min(width, this.size + MARGIN.top + MARGIN.bottom);
    const ratio = window.devicePixelRatio || 1;
    this.canvas.width = Math.round(width * ratio);
    this.canvas.height = Math.round(height * ratio);
    this.canvas.style.width = `${width}px`;
    this.canvas.style.height = `${height}px`;
    const ctx = this.canvas.getContext("2d");
    if (!ctx) return;
    ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
    ctx.clearRect(0, 0, width, height);
    ctx.font = "12px system-ui, sans-serif";
    ctx.fillStyle = "#222";
    ctx.fillText(this.title, MARGIN.left, 16);

    // Decimate each path for display only, along the path (xypath.ts): not by the min/max
    // envelope of the time plots, which pairs the x and y extremes of different samples, nor
    // by strides, which cut chords across a fast path.
    const maxPoints = 20_000;
    const paths = this.series.map((s) => ({ spec: s, ...decimatePath(s.x, s.y, maxPoints) }));
    this.pointsDrawn = paths.reduce((total, p) => total + p.xs.filter(Number.isFinite).length, 0);
    this.element.dataset.points = String(this.pointsDrawn);
    let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
    for (const p of paths) {
      for (const v of p.xs) if (Number.isFinite(v)) { x0 = Math.min(x0, v); x1 = Math.max(x1, v); }
      for (const v of p.ys) if (Number.isFinite(v)) { y0 = Math.min(y0, v); y1 = Math.max(y1, v); }
    }
    const plotW = width - MARGIN.left - MARGIN.right;
    const plotH = height - MARGIN.top - MARGIN.bottom;
    if (!Number.isFinite(x0)) {
      ctx.fillStyle = "#888";
      ctx.fillText("no samples yet", MARGIN.left + 10, MARGIN.top + 20);
      return;
    }
    // Equal scales: one µm/pixel on both axes, the larger span decides, the other is centred.
    const span = Math.max(x1 - x0, y1 - y0, 1e-9) * 1.08;
    const scale = Math.min(plotW, plotH) / span;
    const cx = (x0 + x1) / 2, cy = (y0 + y1) / 2;
    const halfW = plotW / scale / 2, halfH = plotH / scale / 2;
    const px = (x: number) => MARGIN.left + (x - (cx - halfW)) * scale;
    const py = (y: number) => MARGIN.top + plotH - (y - (cy - halfH)) * scale;

    // Grid and ticks (the same step on both axes).
    const step = tickStep(Math.max(2 * halfW, 2 * halfH), 6);
    ctx.strokeStyle = "#e4e4e4";
    ctx.fillStyle = "#555";
    ctx.lineWidth = 1;
    ctx.setLineDash([]);
    for (let v = Math.ceil((cx - halfW) / step) * step; v <= cx + halfW; v += step) {
      ctx.beginPath(); ctx.moveTo(px(v), MARGIN.top); ctx.lineTo(px(v), MARGIN.top + plotH); ctx.stroke();
      ctx.fillText(String(Number(v.toPrecision(6))), px(v) - 10, MARGIN.top + plotH + 14);
    }
    ctx.textAlign = "right";
    for (let v = Math.ceil((cy - halfH) / step) * step; v <= cy + halfH; v += step) {
      ctx.beginPath(); ctx.moveTo(MARGIN.left, py(v)); ctx.lineTo(MARGIN.left + plotW, py(v)); ctx.stroke();
      ctx.fillText(String(Number(v.toPrecision(6))), MARGIN.left - 6, py(v) + 4);
    }
    ctx.textAlign = "left";
    ctx.strokeStyle = "#999";
    ctx.strokeRect(MARGIN.left, MARGIN.top, plotW, plotH);
    ctx.fillStyle = "#333";
    ctx.fillText("x (µm)", MARGIN.left + plotW / 2 - 16, height - 6);
    ctx.save();
    ctx.translate(14, MARGIN.top + plotH / 2 + 16);
    ctx.rotate(-Math.PI / 2);
    ctx.fillText("y (µm)", 0, 0);
    ctx.restore();

    // The paths, clipped to the plot area, and a legend.
    ctx.save();
    ctx.beginPath(); ctx.rect(MARGIN.left, MARGIN.top, plotW, plotH); ctx.clip();
    for (const p of paths) {
      ctx.strokeStyle = p.spec.color;
      ctx.lineWidth = 1.25;
      ctx.setLineDash(p.spec.dash ?? []);
      ctx.beginPath();
      let pen = false; // a NaN lifts the pen: a gap in the record is not drawn as a line
      p.xs.forEach((x, i) => {
        if (!Number.isFinite(x)) { pen = false; return; }
        if (pen) ctx.lineTo(px(x), py(p.ys[i])); else ctx.moveTo(px(x), py(p.ys[i]));
        pen = true;
      });
      ctx.stroke();
    }
    ctx.restore();
    ctx.setLineDash([]);
    // The legend, on its own line under the title.
    let lx = MARGIN.left;
    for (const p of paths) {
      ctx.strokeStyle = p.spec.color;
      ctx.setLineDash(p.spec.dash ?? []);
      ctx.beginPath(); ctx.moveTo(lx, 30); ctx.lineTo(lx + 22, 30); ctx.stroke();
      ctx.setLineDash([]);
      ctx.fillStyle = "#333";
      ctx.fillText(p.spec.label, lx + 26, 34);
      lx += 44 + ctx.measureText(p.spec.label).width;
    }
  }
}
