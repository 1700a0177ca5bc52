/**
 * The plots of a mapping of several coordinates (issue 15): per coordinate a slice of the estimate
 * (each signal against that coordinate, the others at the reference; uPlot, as the 1-D plots) and,
 * for n = 2, the plane of the two coordinates (SVG): the estimate's contour lines per signal from
 * the function's grid, the tuples and a corrective loop's path. Each plot is named, described in
 * words and offers its numbers as a table, like the 1-D plots.
 */
import { useId, useLayoutEffect, useRef, useState } from "react";
import type uPlot from "uplot";
import type { NdFunction, NdLoop, NdTuple } from "../api/client";
import { qty, sig, sourceInfo, unitSymbol } from "../format";
import { Chart, type ChartOptions } from "./Chart";
import { PlotTable, spread } from "./FunctionPlots";

/** One colour (and dash, for who cannot tell the colours apart) per signal. */
export const SIGNAL_STYLES = [
  { colour: "#1f6feb", dash: "" },
  { colour: "#c2410c", dash: "7 4" },
  { colour: "#2ca02c", dash: "2 3" },
  { colour: "#9467bd", dash: "10 3 2 3" },
  { colour: "#8c564b", dash: "" },
  { colour: "#e377c2", dash: "7 4" },
];
export const signalStyle = (k: number) => SIGNAL_STYLES[k % SIGNAL_STYLES.length];

const AXIS = { stroke: "#444", grid: { stroke: "#e6e8eb", width: 1 }, ticks: { stroke: "#ccc", width: 1 } };
const FONT = "12px system-ui, sans-serif";

const finite = (v: number | null | undefined): v is number => v != null && Number.isFinite(v);

function lohi(values: (number | null | undefined)[]): [number, number] | null {
  const f = values.filter(finite);
  return f.length ? [Math.min(...f), Math.max(...f)] : null;
}

/** A signal's unit as a suffix: " N", "" for none. */
const su = (unit: string) => (unit ? ` ${unit}` : "");

/** One coordinate's slice: each signal against it, the others at the reference. */
export function SliceChart({ fn, k }: { fn: NdFunction; k: number }) {
  const slice = fn.slices[k];
  const c = fn.coordinates[k];
  const others = fn.coordinates.filter((_, j) => j !== k).map((o) => o.name);
  const units = [...new Set(fn.signals.map((s) => s.unit))];
  const data: (number | null)[][] = [slice.x, ...slice.signals];
  const build = (): ChartOptions => ({
    legend: { show: false },
    cursor: { drag: { x: false, y: false }, points: { size: 6 } },
    scales: { x: { time: false } },
    axes: [
      { ...AXIS, font: FONT, labelFont: FONT, label: `${c.name} from the reference (${unitSymbol(c.unit)})` },
      { ...AXIS, font: FONT, labelFont: FONT, label: `Signal change${units.length === 1 && units[0] ? ` (${units[0]})` : ""}`, size: 56 },
    ],
    series: [
      {},
      ...fn.signals.map((s, i) => ({
        label: s.name,
        stroke: signalStyle(i).colour,
        width: 2.2,
        dash: signalStyle(i).dash ? signalStyle(i).dash.split(" ").map(Number) : undefined,
        points: { show: false },
        spanGaps: false,
      })),
    ],
  });
  const a = slice.x[0];
  const b = slice.x[slice.x.length - 1];
  const parts = fn.signals.map((s, i) => {
    const first = slice.signals[i].find(finite);
    const last = [...slice.signals[i]].reverse().find(finite);
    return first == null ? `${s.name} has no estimate here` : `${s.name} goes from ${sig(first)} to ${sig(last)}${su(s.unit)}`;
  });
  const err = lohi(slice.expected_error[k]);
  const missing = slice.signals.flat().filter((v) => !finite(v)).length;
  const description =
    `Along ${c.name} from ${qty(a, c.unit)} to ${qty(b, c.unit)}${others.length ? ` (${others.join(", ")} at the reference)` : ""}: ${parts.join("; ")}.` +
    (err ? ` The expected error of ${c.name} is ±${qty(err[0], c.unit, { sign: false })} to ±${qty(err[1], c.unit, { sign: false })}.` : "") +
    (missing ? ` ${missing} point${missing === 1 ? "" : "s"} without an estimate (no inverse there).` : "");
  const rows = spread(slice.x.length, 11);
  return (
    <div className="plot-wrap" data-testid={`nd-slice-${c.name}`}>
      <Chart
        build={build}
        data={data as unknown as uPlot.AlignedData}
        height={240}
        rebuild={`${fn.mapping_id} ${k} ${fn.signals.length}`}
        label={`Slice along ${c.name}: each signal's change for ${c.name} (${unitSymbol(c.unit)}), the other coordinates at the reference`}
        description={description}
      />
      <div className="legend" aria-hidden="true">
        {fn.signals.map((s, i) => (
          <span key={s.name}>
            <svg width="26" height="8">
              <line x1="1" y1="4" x2="25" y2="4" stroke={signalStyle(i).colour} strokeWidth="2.5" strokeDasharray={signalStyle(i).dash} />
            </svg>
            {s.name} <span className="muted">({s.expression})</span>
          </span>
        ))}
      </div>
      <p className="small muted" data-testid={`nd-slice-error-${c.name}`}>
        {err ? (
          <>
            Expected error of {c.name} along this slice: ±{qty(err[0], c.unit, { sign: false })} … ±{qty(err[1], c.unit, { sign: false })} (tolerance ±
            {qty(c.tolerance, c.unit, { sign: false })}).
          </>
        ) : (
          "No expected error along this slice."
        )}
      </p>
      <PlotTable
        caption={`The estimate along ${c.name}`}
        head={[`${c.name} (${unitSymbol(c.unit)})`, ...fn.signals.map((s) => `${s.name}${s.unit ? ` (${s.unit})` : ""}`), ...fn.coordinates.map((o) => `± ${o.name} (${unitSymbol(o.unit)})`)]}
        rows={rows.map((i) => [
          qty(slice.x[i], c.unit),
          ...slice.signals.map((col) => sig(col[i])),
          ...fn.coordinates.map((o, j) => qty(slice.expected_error[j][i], o.unit, { sign: false })),
        ])}
        testid={`nd-slice-table-${c.name}`}
      />
    </div>
  );
}

// ------------------------------------------------------------------ the plane (n = 2)

/** Round steps for contour levels: 1, 2, 5 × 10^k. */
function niceStep(span: number, count: number): number {
  const raw = span / count;
  const p = 10 ** Math.floor(Math.log10(raw));
  const f = raw / p;
  return (f < 1.5 ? 1 : f < 3.5 ? 2 : f < 7.5 ? 5 : 10) * p;
}

export function contourLevels(values: (number | null)[][], count = 8): number[] {
  const r = lohi(values.flat());
  if (!r || r[1] - r[0] <= 0) return [];
  const step = niceStep(r[1] - r[0], count);
  const out: number[] = [];
  for (let v = Math.ceil(r[0] / step) * step; v <= r[1] + 1e-12; v += step) out.push(Number(v.toPrecision(10)));
  return out;
}

/** Marching squares: the line segments where the grid's values cross `level` (rows y, columns x). */
export function contourSegments(xs: number[], ys: number[], v: (number | null)[][], level: number): [number, number, number, number][] {
  const out: [number, number, number, number][] = [];
  for (let i = 0; i + 1 < ys.length; i++) {
    for (let j = 0; j + 1 < xs.length; j++) {
      const corners: [number, number, number | null][] = [
        [xs[j], ys[i], v[i]?.[j]],
        [xs[j + 1], ys[i], v[i]?.[j + 1]],
        [xs[j + 1], ys[i + 1], v[i + 1]?.[j + 1]],
        [xs[j], ys[i + 1], v[i + 1]?.[j]],
      ];
      if (corners.some((c) => !finite(c[2]))) continue;
      const pts: [number, number][] = [];
      for (let e = 0; e < 4; e++) {
        const [x0, y0, a] = corners[e] as [number, number, number];
        const [x1, y1, b] = corners[(e + 1) % 4] as [number, number, number];
        if (a > level !== b > level) {
          const t = (level - a) / (b - a);
          pts.push([x0 + t * (x1 - x0), y0 + t * (y1 - y0)]);
        }
      }
      if (pts.length >= 2) out.push([pts[0][0], pts[0][1], pts[1][0], pts[1][1]]);
      if (pts.length === 4) out.push([pts[2][0], pts[2][1], pts[3][0], pts[3][1]]);
    }
  }
  return out;
}

const PAD = { left: 58, right: 16, top: 14, bottom: 46 };

/** The width of `ref`'s element as it is laid out (the plane is drawn at its real size, so its
 *  text stays readable on a phone rather than shrinking with a fixed viewBox). */
function useWidth(fallback: number): [React.RefObject<HTMLDivElement | null>, number] {
  const ref = useRef<HTMLDivElement>(null);
  const [w, setW] = useState(fallback);
  useLayoutEffect(() => {
    const el = ref.current;
    if (!el) return;
    const on = () => setW(Math.max(260, Math.floor(el.clientWidth)));
    on();
    const ro = new ResizeObserver(on);
    ro.observe(el);
    return () => ro.disconnect();
  }, []);
  return [ref, w];
}

/** The plane of the two coordinates: contours of each signal, the tuples, a loop's path. */
export function PlanePlot({ fn, loop }: { fn: NdFunction; loop: NdLoop | null }) {
  const descriptionId = useId();
  const [box, width] = useWidth(600);
  const grid = fn.grid;
  if (!grid) return null;
  const W = Math.min(width, 760);
  const H = Math.round(Math.min(W * 0.8, 560));
  const [cx, cy] = fn.coordinates;
  const xr: [number, number] = [Math.min(cx.range_lo, grid.x[0]), Math.max(cx.range_hi, grid.x[grid.x.length - 1])];
  const yr: [number, number] = [Math.min(cy.range_lo, grid.y[0]), Math.max(cy.range_hi, grid.y[grid.y.length - 1])];
  const pw = W - PAD.left - PAD.right;
  const ph = H - PAD.top - PAD.bottom;
  const px = (x: number) => PAD.left + ((x - xr[0]) / (xr[1] - xr[0])) * pw;
  const py = (y: number) => PAD.top + ph - ((y - yr[0]) / (yr[1] - yr[0])) * ph;
  const ticks = (r: [number, number]) => {
    const s = niceStep(r[1] - r[0], 6);
    const out: number[] = [];
    for (let v = Math.ceil(r[0] / s) * s; v <= r[1] + 1e-9; v += s) out.push(Number(v.toPrecision(10)));
    return out;
  };
  const levels = grid.signals.map((g) => contourLevels(g, 8));
  const tuples = fn.tuples.filter((t) => t.active);
  const path = loop ? loop.steps.map((s) => s.correction) : [];
  const pending = loop && loop.status === "running" && loop.move ? loop.correction : null;
  const tol = { x: cx.tolerance, y: cy.tolerance };

  const bySource = new Map<string, number>();
  for (const t of tuples) bySource.set(t.source, (bySource.get(t.source) ?? 0) + 1);
  const contourWords = fn.signals
    .map((s, k) => {
      const r = lohi(grid.signals[k].flat());
      return r ? `${s.name} from ${sig(r[0])} to ${sig(r[1])}${su(s.unit)} (${levels[k].length} contour lines)` : `${s.name}: no estimate`;
    })
    .join("; ");
  const end = path[path.length - 1];
  const loopWords = loop
    ? ` Corrective loop #${loop.number} (${loop.status.replace("_", " ")}): ${path.length} reading${path.length === 1 ? "" : "s"}, ${loop.moves} move${loop.moves === 1 ? "" : "s"}, from the reference to ${cx.name} = ${qty(end?.[0], cx.unit)}, ${cy.name} = ${qty(end?.[1], cy.unit)}.`
    : "";
  const description =
    `The plane of ${cx.name} (${qty(xr[0], cx.unit)} to ${qty(xr[1], cx.unit)}) and ${cy.name} (${qty(yr[0], cy.unit)} to ${qty(yr[1], cy.unit)}). ` +
    `The estimate's signals over it: ${contourWords}. ` +
    `${tuples.length} tuple${tuples.length === 1 ? "" : "s"}${tuples.length ? ` (${[...bySource].map(([k, n]) => `${n} ${sourceInfo(k).label.toLowerCase()}`).join(", ")})` : ""}.` +
    loopWords;

  const gi = spread(grid.y.length, 7);
  const gj = spread(grid.x.length, 7);
  return (
    <div className="plot-wrap plane" data-testid="nd-plane" ref={box}>
      <svg
        viewBox={`0 0 ${W} ${H}`}
        className="plane-svg"
        width={W}
        height={H}
        role="img"
        aria-label={`The plane of ${cx.name} and ${cy.name}: the estimate's contour lines, the tuples${loop ? " and corrective loop's path" : ""}`}
        aria-describedby={descriptionId}
      >
        <rect x={PAD.left} y={PAD.top} width={pw} height={ph} fill="#fff" stroke="#c4cbd3" />
        {ticks(xr).map((v) => (
          <g key={`x${v}`}>
            <line x1={px(v)} x2={px(v)} y1={PAD.top} y2={PAD.top + ph} stroke="#eef0f3" />
            <text x={px(v)} y={PAD.top + ph + 16} textAnchor="middle" className="tick">
              {qty(v, "", { sign: false }).trim()}
            </text>
          </g>
        ))}
        {ticks(yr).map((v) => (
          <g key={`y${v}`}>
            <line x1={PAD.left} x2={PAD.left + pw} y1={py(v)} y2={py(v)} stroke="#eef0f3" />
            <text x={PAD.left - 6} y={py(v) + 4} textAnchor="end" className="tick">
              {qty(v, "", { sign: false }).trim()}
            </text>
          </g>
        ))}
        <text x={PAD.left + pw / 2} y={H - 8} textAnchor="middle" className="axis-label">
          {cx.name} from the reference ({unitSymbol(cx.unit)})
        </text>
        <text x={14} y={PAD.top + ph / 2} textAnchor="middle" className="axis-label" transform={`rotate(-90 14 ${PAD.top + ph / 2})`}>
          {cy.name} from the reference ({unitSymbol(cy.unit)})
        </text>
        {/* the range box, dashed */}
        <rect
          x={px(cx.range_lo)}
          y={py(cy.range_hi)}
          width={px(cx.range_hi) - px(cx.range_lo)}
          height={py(cy.range_lo) - py(cy.range_hi)}
          fill="none"
          stroke="#777"
          strokeDasharray="5 4"
        />
        <g data-testid="nd-contours">
          {grid.signals.map((g, k) => (
            <g key={k} stroke={signalStyle(k).colour} strokeDasharray={signalStyle(k).dash} fill="none" data-signal={fn.signals[k].name}>
              {levels[k].map((level) => {
                const segs = contourSegments(grid.x, grid.y, g, level);
                if (!segs.length) return null;
                const d = segs.map(([a, b, c, e]) => `M${px(a).toFixed(1)} ${py(b).toFixed(1)}L${px(c).toFixed(1)} ${py(e).toFixed(1)}`).join("");
                return <path key={level} d={d} strokeWidth={Math.abs(level) < 1e-12 ? 2.6 : 1.2} opacity={Math.abs(level) < 1e-12 ? 1 : 0.75} data-level={level} />;
              })}
            </g>
          ))}
        </g>
        {/* the reference, and the tolerance box around it */}
        <rect x={px(-tol.x)} y={py(tol.y)} width={px(tol.x) - px(-tol.x)} height={py(-tol.y) - py(tol.y)} fill="rgba(23,114,47,0.12)" stroke="#17722f" />
        <path d={`M${px(0)} ${py(0) - 7}L${px(0) + 7} ${py(0)}L${px(0)} ${py(0) + 7}L${px(0) - 7} ${py(0)}Z`} fill="#111" />
        <g data-testid="nd-plane-tuples">
          {tuples.map((t) => (
            <circle key={t.id} cx={px(t.x[0])} cy={py(t.x[1])} r={4.5} fill={sourceInfo(t.source).colour} stroke="#fff" strokeWidth={1} data-tuple={t.id}>
              <title>{tupleTitle(t, fn)}</title>
            </circle>
          ))}
        </g>
        {loop && path.length > 0 && (
          <g data-testid="nd-loop-path" data-loop={loop.id}>
            <polyline points={path.map((c) => `${px(c[0])},${py(c[1])}`).join(" ")} fill="none" stroke="#111" strokeWidth={2} />
            {pending && <line x1={px(end[0])} y1={py(end[1])} x2={px(pending[0])} y2={py(pending[1])} stroke="#111" strokeWidth={2} strokeDasharray="4 3" />}
            {path.map((c, i) => (
              <g key={i} data-step={i}>
                <circle cx={px(c[0])} cy={py(c[1])} r={7.5} fill="rgba(255,255,255,0.8)" stroke="#111" strokeWidth={1.6} />
                <text x={px(c[0])} y={py(c[1]) + 3.5} textAnchor="middle" className="step-no">
                  {i}
                </text>
              </g>
            ))}
          </g>
        )}
      </svg>
      <p id={descriptionId} className="sr-only" data-testid="chart-description">
        {description}
      </p>
      <div className="legend" aria-hidden="true">
        {fn.signals.map((s, i) => (
          <span key={s.name}>
            <svg width="26" height="8">
              <line x1="1" y1="4" x2="25" y2="4" stroke={signalStyle(i).colour} strokeWidth="2.5" strokeDasharray={signalStyle(i).dash} />
            </svg>
            {s.name} contours (thick: no change)
          </span>
        ))}
        {[...bySource.keys()].map((k) => (
          <span key={k}>
            <span className="dot" style={{ background: sourceInfo(k).colour }} /> {sourceInfo(k).label}
          </span>
        ))}
        <span>
          <span className="dot" style={{ background: "rgba(23,114,47,0.25)", border: "1px solid #17722f", borderRadius: 2 }} /> tolerance around the reference
        </span>
        {loop && <span>○ 0, 1, 2 … loop #{loop.number}'s readings, at the correction made so far</span>}
      </div>
      <PlotTable
        caption={`The estimate's signals over the plane of ${cx.name} and ${cy.name}`}
        head={[`${cx.name} (${unitSymbol(cx.unit)})`, `${cy.name} (${unitSymbol(cy.unit)})`, ...fn.signals.map((s) => `${s.name}${s.unit ? ` (${s.unit})` : ""}`)]}
        rows={gi.flatMap((i) => gj.map((j) => [qty(grid.x[j], cx.unit), qty(grid.y[i], cy.unit), ...grid.signals.map((g) => sig(g[i][j]))]))}
        testid="nd-plane-table"
      />
    </div>
  );
}

function tupleTitle(t: NdTuple, fn: NdFunction): string {
  const x = fn.coordinates.map((c, i) => `${c.name} ${qty(t.x[i], c.unit)}`).join(", ");
  const s = fn.signals.map((g, i) => `${g.name} ${sig(t.s[i])}${su(g.unit)}`).join(", ");
  return `Tuple #${t.id} (${sourceInfo(t.source).label}${t.loop_id != null ? `, loop ${t.loop_id}` : ""}): ${x}; ${s}`;
}
