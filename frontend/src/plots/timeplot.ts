// One uPlot chart of several signals against time (s), sized to its container.

import uPlot from "uplot";
import { decimateForDisplay, type Column } from "./decimate";
import { paddedRange, tickLabels } from "./ticks";

export interface SeriesSpec {
  label: string;
  color: string;
  dash?: number[];
}

export interface TimePlotOptions {
  title: string;
  yLabel: string;
  series: SeriesSpec[];
  height?: number;
  xLabel?: string;
}

export class TimePlot {
  readonly element: HTMLDivElement;
  private chart: uPlot;
  private observer: ResizeObserver;
  /** Points drawn after the last setData (what reached the canvas, after display decimation). */
  pointsDrawn = 0;

  constructor(container: HTMLElement, readonly options: TimePlotOptions) {
    this.element = document.createElement("div");
    this.element.className = "plot";
    this.element.dataset.plot = options.title;
    container.append(this.element);
    const width = Math.max(300, container.clientWidth || 600);
    this.chart = new uPlot({
      title: options.title,
      width,
      height: options.height ?? 220,
      // The y range from the data (not uPlot's 0–100 when a series has no sample yet).
      scales: { x: { time: false }, y: { range: (_u, min, max) => paddedRange(min, max) } },
      legend: { live: true },
      series: [
        { label: options.xLabel ?? "t (s)" },
        ...options.series.map((s) => ({ label: s.label, stroke: s.color, width: 1.25, dash: s.dash, spanGaps: false })),
      ],
      // Labels with the decimals their tick step needs, at every zoom (ticks.ts).
      axes: [{ label: options.xLabel ?? "t (s)", values: (_u, splits) => tickLabels(splits) },
        { label: options.yLabel, size: 60, values: (_u, splits) => tickLabels(splits) }],
    }, [[], ...options.series.map(() => [])] as unknown as uPlot.AlignedData, this.element);
    this.observer = new ResizeObserver(() => {
      const w = this.element.clientWidth;
      if (w > 0 && Math.abs(w - this.chart.width) > 2) this.chart.setSize({ width: w, height: this.chart.height });
    });
    this.observer.observe(this.element);
  }

  /** Draw ``ys`` against ``x``, decimated to about two points per pixel. */
  setData(x: ArrayLike<number>, ys: Column[]): void {
    const maxPoints = Math.max(200, 2 * (this.chart.width || 800));
    const d = decimateForDisplay(x, ys, maxPoints);
    this.pointsDrawn = d.x.length;
    this.element.dataset.points = String(d.x.length);
    this.chart.setData([d.x, ...d.ys] as unknown as uPlot.AlignedData);
  }

  destroy(): void {
    this.observer.disconnect();
    this.chart.destroy();
    this.element.remove();
  }
}
