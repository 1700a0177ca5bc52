import { useEffect, useId, useLayoutEffect, useRef } from "react";
import uPlot from "uplot";
import "uplot/dist/uPlot.min.css";

export type ChartOptions = Omit<uPlot.Options, "width" | "height">;

/**
 * A uPlot chart that fills its container's width. `build` makes the options (called again when
 * `rebuild` changes); `data` updates in place (uPlot redraws thousands of points in a frame).
 * A canvas says nothing to a screen reader: `label` names the chart (role "img") and
 * `description` says in words what it shows (the plots offer their numbers as a table too).
 */
export function Chart({
  build,
  data,
  height,
  rebuild,
  onChart,
  className,
  label,
  description,
}: {
  build: () => ChartOptions;
  data: uPlot.AlignedData;
  height: number;
  rebuild?: unknown;
  onChart?: (u: uPlot | null) => void;
  className?: string;
  label: string;
  description?: string;
}) {
  const descriptionId = useId();
  const box = useRef<HTMLDivElement>(null);
  const plot = useRef<uPlot | null>(null);
  const dataRef = useRef(data);
  dataRef.current = data;

  useLayoutEffect(() => {
    const el = box.current;
    if (!el) return;
    const width = Math.max(200, el.clientWidth);
    const u = new uPlot({ ...build(), width, height }, dataRef.current, el);
    plot.current = u;
    onChart?.(u);
    const ro = new ResizeObserver(() => {
      const w = Math.max(200, el.clientWidth);
      if (Math.abs(w - u.width) > 1) u.setSize({ width: w, height });
    });
    ro.observe(el);
    return () => {
      ro.disconnect();
      onChart?.(null);
      u.destroy();
      plot.current = null;
    };
    // eslint-disable-next-line react-hooks/exhaustive-deps
  }, [rebuild, height]);

  useEffect(() => {
    plot.current?.setData(data, true);
  }, [data]);

  return (
    <>
      <div ref={box} className={className ?? "chart"} role="img" aria-label={label} aria-describedby={description ? descriptionId : undefined} />
      {description && (
        <p id={descriptionId} className="sr-only" data-testid="chart-description">
          {description}
        </p>
      )}
    </>
  );
}
