import { useEffect, useMemo, useRef, useState } from "react";
import type uPlot from "uplot";
import type { ChangeFunction, Tuple } from "../api/client";
import { pct, qty, sig, sourceInfo, uncertaintyText, unitSymbol, when } from "../format";
import { Chart, type ChartOptions } from "./Chart";

export interface PlotTuple extends Tuple {
  /** Active at the moment shown (now, or the time slider's moment). */
  shownActive: boolean;
  /** 0 = oldest … 1 = newest, for fading by age. */
  age: number;
}

const AXIS = { stroke: "#444", grid: { stroke: "#e6e8eb", width: 1 }, ticks: { stroke: "#ccc", width: 1 } };
const FONT = "12px system-ui, sans-serif";

function hexAlpha(hex: string, alpha: number): string {
  const n = parseInt(hex.slice(1), 16);
  return `rgba(${(n >> 16) & 255},${(n >> 8) & 255},${n & 255},${alpha.toFixed(3)})`;
}

function extent(values: number[], extra: number[] = []): [number, number] {
  let lo = Infinity;
  let hi = -Infinity;
  for (const v of [...values, ...extra]) {
    if (Number.isFinite(v)) {
      if (v < lo) lo = v;
      if (v > hi) hi = v;
    }
  }
  if (!Number.isFinite(lo)) return [-1, 1];
  if (lo === hi) return [lo - 1, hi + 1];
  const pad = (hi - lo) * 0.08;
  return [lo - pad, hi + pad];
}

function shadeRangeOutside(u: uPlot, lo: number, hi: number, scale: "x" | "y") {
  const ctx = u.ctx;
  const { left, top, width, height } = u.bbox;
  ctx.save();
  ctx.fillStyle = "rgba(120,120,120,0.10)";
  if (scale === "x") {
    const a = u.valToPos(lo, "x", true);
    const b = u.valToPos(hi, "x", true);
    if (a > left) ctx.fillRect(left, top, a - left, height);
    if (b < left + width) ctx.fillRect(b, top, left + width - b, height);
    ctx.strokeStyle = "#777";
    ctx.setLineDash([5, 4]);
    ctx.lineWidth = 1.5;
    for (const p of [a, b]) {
      ctx.beginPath();
      ctx.moveTo(p, top);
      ctx.lineTo(p, top + height);
      ctx.stroke();
    }
  } else {
    const a = u.valToPos(hi, "y", true);
    const b = u.valToPos(lo, "y", true);
    if (a > top) ctx.fillRect(left, top, width, a - top);
    if (b < top + height) ctx.fillRect(left, b, width, top + height - b);
    ctx.strokeStyle = "#777";
    ctx.setLineDash([5, 4]);
    ctx.lineWidth = 1.5;
    for (const p of [a, b]) {
      ctx.beginPath();
      ctx.moveTo(left, p);
      ctx.lineTo(left + width, p);
      ctx.stroke();
    }
  }
  ctx.restore();
}

/** The noise band's shade (amber), apart from the expected error's blue where they overlap. */
export const NOISE_FILL = "rgba(217,119,6,0.14)";

function shadeNoise(u: uPlot, nb: number, scale: "x" | "y") {
  const ctx = u.ctx;
  const { left, top, width, height } = u.bbox;
  ctx.save();
  ctx.beginPath();
  ctx.rect(left, top, width, height);
  ctx.clip();
  ctx.fillStyle = NOISE_FILL; // amber: apart from the blue of the expected error
  if (scale === "y") {
    const a = u.valToPos(nb, "y", true);
    const b = u.valToPos(-nb, "y", true);
    ctx.fillRect(left, a, width, b - a);
  } else {
    const a = u.valToPos(-nb, "x", true);
    const b = u.valToPos(nb, "x", true);
    ctx.fillRect(a, top, b - a, height);
  }
  ctx.restore();
}

/** `before`'s curve at the x of `fn`'s curve (linear in between; null outside it). */
/** `k` indices spread evenly over 0 … n−1 (all of them when n ≤ k). */
export function spread(n: number, k: number): number[] {
  if (n <= k) return Array.from({ length: n }, (_, i) => i);
  return Array.from({ length: k }, (_, i) => Math.round((i * (n - 1)) / (k - 1)));
}

/** A plot's numbers as a table, folded away under the plot (for a screen reader, or to copy). */
export function PlotTable({ caption, head, rows, testid }: { caption: string; head: string[]; rows: string[][]; testid: string }) {
  return (
    <details className="plot-table" data-testid={testid}>
      <summary>The numbers as a table</summary>
      <table className="table compact">
        <caption className="sr-only">{caption}</caption>
        <thead>
          <tr>
            {head.map((h) => (
              <th key={h} scope="col" className="num">
                {h}
              </th>
            ))}
          </tr>
        </thead>
        <tbody>
          {rows.map((r, i) => (
            <tr key={i}>
              {r.map((c, j) => (
                <td key={j} className="num">
                  {c}
                </td>
              ))}
            </tr>
          ))}
        </tbody>
      </table>
    </details>
  );
}

export function curveAt(before: ChangeFunction, xs: number[]): (number | null)[] {
  const bx = before.curve.x;
  const bs = before.curve.s;
  let j = 0;
  return xs.map((x) => {
    if (!bx.length || x < bx[0] || x > bx[bx.length - 1]) return null;
    while (j < bx.length - 2 && bx[j + 1] < x) j++;
    while (j > 0 && bx[j] > x) j--;
    const x0 = bx[j];
    const x1 = bx[Math.min(j + 1, bx.length - 1)];
    if (x1 === x0) return bs[j];
    return bs[j] + ((bs[Math.min(j + 1, bs.length - 1)] - bs[j]) * (x - x0)) / (x1 - x0);
  });
}

export const BEFORE_COLOUR = "#c2410c";

/** A tuple whose x is an interval (x ± x_uncertainty, a confirmed estimate) rather than exact. */
export const censored = (t: Tuple) => t.x_uncertainty > 0;

/** s = f(x): the tuples (by source, faded by age, discarded as grey crosses; exact ones filled,
 * interval-censored ones as rings on a horizontal bar x ± x_uncertainty), the estimate, noise band and range;
 * with `before`, the function as it stood before a drift as a dashed curve. */
export function ChangeFunctionPlot({
  fn,
  tuples,
  highlight,
  before,
  height = 340,
  signalUnit = "",
}: {
  fn: ChangeFunction;
  tuples: PlotTuple[];
  highlight?: number | null;
  before?: ChangeFunction | null;
  height?: number;
  /** the mapping's signal_unit */
  signalUnit?: string;
}) {
  const unit = fn.unit;
  const su = signalUnit ? ` ${signalUnit}` : "";
  const wrap = useRef<HTMLDivElement>(null);
  const beforeS = useMemo(() => (before ? curveAt(before, fn.curve.x) : fn.curve.x.map(() => null)), [before, fn]);
  const state = useRef({ fn, tuples, highlight, beforeS });
  state.current = { fn, tuples, highlight, beforeS };
  const [hover, setHover] = useState<{ t: PlotTuple; left: number; top: number } | null>(null);
  const [cursor, setCursor] = useState<{ x: number; s: number; before: number | null } | null>(null);

  const data = useMemo<uPlot.AlignedData>(() => [fn.curve.x, fn.curve.s, beforeS], [fn, tuples, beforeS]);
  const sortedForDraw = useMemo(
    () => [...tuples].sort((a, b) => Number(a.shownActive) - Number(b.shownActive) || a.age - b.age),
    [tuples],
  );
  const drawRef = useRef(sortedForDraw);
  drawRef.current = sortedForDraw;
  const plotRef = useRef<uPlot | null>(null);

  useEffect(() => plotRef.current?.redraw(false), [highlight]);

  // Where a tuple is drawn, in page coordinates (for pointing at it, e.g. from an end-to-end test).
  useEffect(() => {
    const el = wrap.current as
      | (HTMLDivElement & {
          tuplePosition?: (id: number) => { x: number; y: number } | null;
          tupleBar?: (id: number) => { x0: number; x1: number; y: number } | null;
        })
      | null;
    if (!el) return;
    // The horizontal bar an uncertain tuple is drawn with (null for an exact or hidden one).
    el.tupleBar = (id: number) => {
      const u = plotRef.current;
      const t = drawRef.current.find((x) => x.id === id);
      if (!u || !t || !t.shownActive || !censored(t)) return null;
      const o = u.over.getBoundingClientRect();
      return { x0: o.left + u.valToPos(t.x - t.x_uncertainty, "x"), x1: o.left + u.valToPos(t.x + t.x_uncertainty, "x"), y: o.top + u.valToPos(t.s, "y") };
    };
    el.tuplePosition = (id: number) => {
      const u = plotRef.current;
      const t = drawRef.current.find((x) => x.id === id);
      if (!u || !t) return null;
      const o = u.over.getBoundingClientRect();
      return { x: o.left + u.valToPos(t.x, "x"), y: o.top + u.valToPos(t.s, "y") };
    };
  });

  const build = (): ChartOptions => ({
    legend: { show: false },
    cursor: { drag: { x: false, y: false }, points: { size: 7 } },
    scales: {
      x: {
        time: false,
        range: () => {
          const { range_lo: lo, range_hi: hi } = state.current.fn;
          const pad = (hi - lo) * 0.06;
          return [lo - pad, hi + pad];
        },
      },
      y: {
        range: () => {
          const { fn: f, tuples: ts, beforeS: bs } = state.current;
          const inRange = (i: number) => f.curve.x[i] >= f.range_lo && f.curve.x[i] <= f.range_hi;
          const inside = f.curve.s.filter((_, i) => inRange(i));
          const old = bs.filter((v, i): v is number => v != null && inRange(i));
          return extent([...inside, ...old], [...ts.map((t) => t.s), f.noise_band * 1.5, -f.noise_band * 1.5]);
        },
      },
    },
    axes: [
      { ...AXIS, font: FONT, labelFont: FONT, label: `Part displaced from the reference, x (${unitSymbol(unit)})` },
      { ...AXIS, font: FONT, labelFont: FONT, label: `Signal change from the reference, s${signalUnit ? ` (${signalUnit})` : ""}`, size: 60 },
    ],
    series: [
      {},
      { label: "Estimate", stroke: "#1f6feb", width: 2.5, points: { show: false } },
      { label: "Before the drift", stroke: BEFORE_COLOUR, width: 2, dash: [7, 5], points: { show: false }, spanGaps: false },
    ],
    hooks: {
      drawClear: [
        (u) => {
          const f = state.current.fn;
          shadeNoise(u, f.noise_band, "y");
          shadeRangeOutside(u, f.range_lo, f.range_hi, "x");
        },
      ],
      // the points under the estimate line, so the line stays visible among thousands
      drawAxes: [
        (u) => {
          const ctx = u.ctx;
          const { left, top, width, height: h } = u.bbox;
          const dpr = window.devicePixelRatio || 1;
          ctx.save();
          ctx.beginPath();
          ctx.rect(left, top, width, h);
          ctx.clip();
          const n = drawRef.current.length;
          const r = (n > 1000 ? 2.4 : n > 200 ? 3.4 : 5) * dpr; // thousands of points stay readable
          for (const t of drawRef.current) {
            const px = u.valToPos(t.x, "x", true);
            const py = u.valToPos(t.s, "y", true);
            if (!t.shownActive) {
              ctx.strokeStyle = "rgba(90,90,90,0.75)";
              ctx.lineWidth = 1.6 * dpr;
              ctx.beginPath();
              ctx.moveTo(px - r, py - r);
              ctx.lineTo(px + r, py + r);
              ctx.moveTo(px + r, py - r);
              ctx.lineTo(px - r, py + r);
              ctx.stroke();
              continue;
            }
            const colour = sourceInfo(t.source).colour;
            const alpha = 0.35 + 0.65 * t.age;
            if (censored(t)) {
              // the truth lies somewhere on the bar: x ± x_uncertainty, with end caps
              const a = u.valToPos(t.x - t.x_uncertainty, "x", true);
              const b = u.valToPos(t.x + t.x_uncertainty, "x", true);
              const cap = Math.max(2.5 * dpr, r * 0.9);
              ctx.strokeStyle = hexAlpha(colour, alpha * 0.8);
              ctx.lineWidth = (n > 1000 ? 1 : 1.6) * dpr;
              ctx.beginPath();
              ctx.moveTo(a, py);
              ctx.lineTo(b, py);
              ctx.moveTo(a, py - cap);
              ctx.lineTo(a, py + cap);
              ctx.moveTo(b, py - cap);
              ctx.lineTo(b, py + cap);
              ctx.stroke();
              // a ring, not a filled dot: x itself is only where the estimate said
              ctx.fillStyle = hexAlpha("#ffffff", Math.min(1, alpha + 0.3));
              ctx.strokeStyle = hexAlpha(colour, alpha);
              ctx.lineWidth = (n > 1000 ? 1.2 : 1.8) * dpr;
              ctx.beginPath();
              ctx.arc(px, py, r * 0.85, 0, 2 * Math.PI);
              ctx.fill();
              ctx.stroke();
              continue;
            }
            ctx.fillStyle = hexAlpha(colour, alpha);
            ctx.strokeStyle = hexAlpha("#ffffff", Math.min(1, alpha + 0.2));
            ctx.lineWidth = 1 * dpr;
            ctx.beginPath();
            ctx.arc(px, py, r, 0, 2 * Math.PI);
            ctx.fill();
            if (n <= 200) ctx.stroke();
          }
          ctx.restore();
        },
      ],
      draw: [
        (u) => {
          const ctx = u.ctx;
          const { left, top, width, height: h } = u.bbox;
          const dpr = window.devicePixelRatio || 1;
          ctx.save();
          ctx.beginPath();
          ctx.rect(left, top, width, h);
          ctx.clip();
          // the reference itself: nothing moved, nothing changed
          const ox = u.valToPos(0, "x", true);
          const oy = u.valToPos(0, "y", true);
          ctx.fillStyle = "#111";
          ctx.beginPath();
          ctx.moveTo(ox, oy - 6 * dpr);
          ctx.lineTo(ox + 6 * dpr, oy);
          ctx.lineTo(ox, oy + 6 * dpr);
          ctx.lineTo(ox - 6 * dpr, oy);
          ctx.closePath();
          ctx.fill();
          const hl = state.current.highlight;
          if (hl != null) {
            const t = drawRef.current.find((x) => x.id === hl);
            if (t) {
              ctx.strokeStyle = "#111";
              ctx.lineWidth = 2 * dpr;
              ctx.beginPath();
              ctx.arc(u.valToPos(t.x, "x", true), u.valToPos(t.s, "y", true), 9 * dpr, 0, 2 * Math.PI);
              ctx.stroke();
            }
          }
          ctx.restore();
        },
      ],
      setCursor: [
        (u) => {
          const { left, top, idx } = u.cursor;
          if (left == null || top == null || left < 0) {
            setHover(null);
            setCursor(null);
            return;
          }
          if (idx != null) setCursor({ x: u.data[0][idx] as number, s: u.data[1][idx] as number, before: (u.data[2]?.[idx] as number | null) ?? null });
          let best: PlotTuple | null = null;
          let bestD = 11 * 11;
          for (const t of drawRef.current) {
            const dx = u.valToPos(t.x, "x") - left;
            const dy = u.valToPos(t.s, "y") - top;
            const d = dx * dx + dy * dy;
            if (d <= bestD) {
              bestD = d;
              best = t;
            }
          }
          if (best && wrap.current) {
            const o = u.over.getBoundingClientRect();
            const w = wrap.current.getBoundingClientRect();
            setHover({ t: best, left: o.left - w.left + u.valToPos(best.x, "x"), top: o.top - w.top + u.valToPos(best.s, "y") });
          } else setHover(null);
        },
      ],
    },
  });

  const inRange = spread(fn.curve.x.length, 200).filter((i) => fn.curve.x[i] >= fn.range_lo - 1e-9 && fn.curve.x[i] <= fn.range_hi + 1e-9);
  const rows = spread(inRange.length, 11).map((k) => inRange[k]);
  const shown = tuples.filter((t) => t.shownActive);
  const first = rows[0];
  const last = rows[rows.length - 1];
  const description =
    rows.length > 0
      ? `From x = ${qty(fn.curve.x[first], unit)} to ${qty(fn.curve.x[last], unit)} the estimate's signal change goes from ${sig(fn.curve.s[first])} to ${sig(fn.curve.s[last])}${su}. ` +
        `${shown.length} learned point${shown.length === 1 ? "" : "s"} in use${tuples.length > shown.length ? `, ${tuples.length - shown.length} discarded` : ""}; the noise band is ±${sig(fn.noise_band, false)}${su}.`
      : "No estimate yet.";

  return (
    <div className="plot-wrap" ref={wrap} data-testid="function-plot">
      <Chart
        build={build}
        data={data}
        height={height}
        rebuild={`${unit} ${signalUnit}`}
        onChart={(u) => (plotRef.current = u)}
        label={`Change function: signal change${signalUnit ? ` (${signalUnit})` : ""} for each displacement x (${unitSymbol(unit)})`}
        description={description}
      />
      <div className="plot-readout">
        {cursor ? (
          <>
            At x = <b>{qty(cursor.x, unit)}</b> the estimate expects a signal change of <b>{sig(cursor.s)}{su}</b>
            {before && cursor.before != null ? (
              <>
                ; before the drift: <b>{sig(cursor.before)}</b>
              </>
            ) : null}
            .
          </>
        ) : (
          <>Point at a tuple to see where it came from.</>
        )}
      </div>
      {hover && <TupleTip t={hover.t} unit={unit} signalUnit={signalUnit} left={hover.left} top={hover.top} flip={hover.left > (wrap.current?.clientWidth ?? 0) / 2} />}
      <PlotTable
        caption="The change function at evenly spaced displacements"
        head={[`Displacement x (${unitSymbol(unit)})`, `Signal change s${su}`]}
        rows={rows.map((i) => [qty(fn.curve.x[i], unit), sig(fn.curve.s[i])])}
        testid="function-table"
      />
    </div>
  );
}

export function provenance(t: Tuple): string {
  if (t.attempt_id != null) return `attempt #${t.attempt_number ?? t.attempt_id}`;
  if (t.loop_id != null) return `corrective loop #${t.loop_number ?? t.loop_id}`;
  if (t.source === "seed") return t.note ? `seed: ${t.note}` : "entered by hand / imported";
  return "–";
}

function TupleTip({ t, unit, signalUnit, left, top, flip }: { t: PlotTuple; unit: string; signalUnit: string; left: number; top: number; flip?: boolean }) {
  const src = sourceInfo(t.source);
  return (
    <div className={`tip${flip ? " flip" : ""}`} style={{ left, top }} role="tooltip" data-testid="tuple-tip">
      <div className="tip-title">
        <span className="dot" style={{ background: src.colour }} /> Tuple #{t.id} · {src.label}
        {!t.shownActive && <span className="tag grey">discarded</span>}
      </div>
      <div>
        x = <b>{qty(t.x, unit)}</b>, s = <b>{sig(t.s)}{signalUnit ? ` ${signalUnit}` : ""}</b>
      </div>
      <div data-testid="tip-uncertainty">
        {censored(t) ? (
          <>
            The part was within <b>{uncertaintyText(t.x_uncertainty, unit)}</b> of x ({qty(t.x - t.x_uncertainty, unit)} … {qty(t.x + t.x_uncertainty, unit)})
            {t.source === "confirmed_estimate" ? ": the tolerance the estimate was confirmed in" : ""}
          </>
        ) : (
          <>x is exact</>
        )}
      </div>
      <div>From {provenance(t)}</div>
      <div>
        {when(t.created_at)} · by {t.actor}
      </div>
      {t.discard_reason && !t.shownActive && <div className="muted">Discarded: {t.discard_reason}</div>}
    </div>
  );
}

/** x = f⁻¹(s): what the robot is told for a signal, with the expected error around it. */
export function InversePlot({ fn, height = 340, signalUnit = "" }: { fn: ChangeFunction; height?: number; signalUnit?: string }) {
  const unit = fn.unit;
  const state = useRef(fn);
  state.current = fn;
  const [cursor, setCursor] = useState<{ s: number; x: number; e: number } | null>(null);
  const data = useMemo<uPlot.AlignedData>(() => {
    const n = fn.inverse.s.length;
    const idx = Array.from({ length: n }, (_, i) => i).sort((a, b) => fn.inverse.s[a] - fn.inverse.s[b]);
    const s = idx.map((i) => fn.inverse.s[i]);
    const x = idx.map((i) => fn.inverse.x[i]);
    const e = idx.map((i) => fn.expected_error.x[i] ?? 0);
    return [s, x, x.map((v, i) => v - e[i]), x.map((v, i) => v + e[i])];
  }, [fn]);
  const dataRef = useRef(data);
  dataRef.current = data;

  const build = (): ChartOptions => ({
    legend: { show: false },
    cursor: { drag: { x: false, y: false }, points: { size: 7 } },
    scales: {
      x: { time: false },
      y: {
        range: () => {
          const f = state.current;
          const d = dataRef.current;
          const [a, b] = extent([...(d[1] as number[])], [f.range_lo, f.range_hi]);
          const span = b - a;
          return [Math.max(a, f.range_lo - span * 0.25), Math.min(b, f.range_hi + span * 0.25)];
        },
      },
    },
    axes: [
      { ...AXIS, font: FONT, labelFont: FONT, label: `Signal change the controller reads, s${signalUnit ? ` (${signalUnit})` : ""}` },
      { ...AXIS, font: FONT, labelFont: FONT, label: `Correction the robot is told, x (${unitSymbol(unit)})`, size: 60 },
    ],
    series: [
      {},
      { label: "Correction", stroke: "#1f6feb", width: 2.5, points: { show: false } },
      { label: "−expected error", stroke: "rgba(31,111,235,0.35)", width: 1, dash: [4, 4], points: { show: false } },
      { label: "+expected error", stroke: "rgba(31,111,235,0.35)", width: 1, dash: [4, 4], points: { show: false } },
    ],
    bands: [{ series: [3, 2], fill: "rgba(31,111,235,0.12)" }],
    hooks: {
      drawClear: [
        (u) => {
          const f = state.current;
          shadeNoise(u, f.noise_band, "x");
          shadeRangeOutside(u, f.range_lo, f.range_hi, "y");
        },
      ],
      setCursor: [
        (u) => {
          const i = u.cursor.idx;
          if (i == null || u.cursor.left == null || u.cursor.left < 0) return setCursor(null);
          const d = u.data;
          setCursor({ s: d[0][i] as number, x: d[1][i] as number, e: ((d[3][i] as number) - (d[2][i] as number)) / 2 });
        },
      ],
    },
  });

  const su = signalUnit ? ` ${signalUnit}` : "";
  const rows = spread(data[0].length, 11);
  const errs = (data[3] as number[]).map((hi, i) => (hi - (data[2] as number[])[i]) / 2);
  const worst = errs.length ? Math.max(...errs) : null;
  const description =
    rows.length > 0
      ? `A signal change from ${sig(data[0][rows[0]] as number)} to ${sig(data[0][rows[rows.length - 1]] as number)}${su} is answered with a move from ` +
        `${qty(data[1][rows[0]] as number, unit)} to ${qty(data[1][rows[rows.length - 1]] as number, unit)}; within ±${sig(fn.noise_band, false)}${su} the robot does not move. ` +
        `The expected error is at most ±${qty(worst, unit, { sign: false })}.`
      : "No estimate yet.";

  return (
    <div className="plot-wrap" data-testid="inverse-plot">
      <Chart
        build={build}
        data={data}
        height={height}
        rebuild={`${unit} ${signalUnit}`}
        label={`Correction: the move (${unitSymbol(unit)}) the robot is told for each signal change${signalUnit ? ` (${signalUnit})` : ""}`}
        description={description}
      />
      <div className="plot-readout">
        {cursor ? (
          <>
            A signal change of <b>{sig(cursor.s)}{signalUnit ? ` ${signalUnit}` : ""}</b>{" "}
            {Math.abs(cursor.s) <= fn.noise_band ? (
              <>is inside the noise band: no change, the robot stays at the reference.</>
            ) : (
              <>
                → move by <b>{qty(cursor.x, unit)}</b>, expected error ±{qty(cursor.e, unit, { sign: false })}.
              </>
            )}
          </>
        ) : (
          <>Point along the curve to read the correction for a signal.</>
        )}
      </div>
      <PlotTable
        caption="The correction at evenly spaced signal changes"
        head={[`Signal change s${su}`, `Move (${unitSymbol(unit)})`, "± expected error"]}
        rows={rows.map((i) => [
          sig(data[0][i] as number),
          Math.abs(data[0][i] as number) <= fn.noise_band ? "no move" : qty(data[1][i] as number, unit),
          qty(errs[i], unit, { sign: false }),
        ])}
        testid="inverse-table"
      />
    </div>
  );
}

/** Executions beyond which the success plot shows rates per block instead of one dot each. */
export const DOTS_UP_TO = 200;

/** Figures 8–9: success per execution (0/1), the running rate and the rate over the last 20.
 * Up to DOTS_UP_TO executions each one is a dot at 100 % or 0 %; beyond, dots that close
 * together merge into two bands, so each dot is the success rate of a block of executions. */
export function SuccessPlot({
  outcomes,
  height = 260,
  label = "Success per execution",
}: {
  outcomes: { n: number; success: boolean; overall_rate: number; last20_rate: number }[];
  height?: number;
  label?: string;
}) {
  const block = outcomes.length > DOTS_UP_TO ? Math.ceil(outcomes.length / 100) : 1;
  // the blocks (one per execution up to DOTS_UP_TO): where each starts and its success share
  const blocks = useMemo(() => {
    const out: { start: number; first: number; last: number; rate: number }[] = [];
    for (let i = 0; block > 1 && i < outcomes.length; i += block) {
      const part = outcomes.slice(i, i + block);
      out.push({ start: i, first: part[0].n, last: part[part.length - 1].n, rate: part.filter((o) => o.success).length / part.length });
    }
    return out;
  }, [outcomes, block]);
  const data = useMemo<uPlot.AlignedData>(() => {
    const blockRate = outcomes.map(() => null as number | null);
    for (const b of blocks) blockRate[Math.min(b.start + Math.floor(block / 2), outcomes.length - 1)] = 100 * b.rate;
    return [
      outcomes.map((o) => o.n),
      outcomes.map((o) => (block === 1 && o.success ? 100 : null)),
      outcomes.map((o) => (block === 1 && !o.success ? 0 : null)),
      outcomes.map((o) => o.overall_rate * 100),
      outcomes.map((o) => o.last20_rate * 100),
      blockRate,
    ];
  }, [outcomes, blocks, block]);
  const build = (): ChartOptions => ({
    legend: { show: false },
    cursor: { drag: { x: false, y: false } },
    scales: { x: { time: false, range: (_u, lo, hi) => [Math.min(0, lo), Math.max(hi + 1, 10)] }, y: { range: [-8, 108] } },
    axes: [
      { ...AXIS, font: FONT, labelFont: FONT, label: "Execution", incrs: [1, 2, 5, 10, 20, 25, 50, 100, 200, 500, 1000, 2000, 5000] },
      { ...AXIS, font: FONT, labelFont: FONT, label: "Success (%)", size: 52, splits: () => [0, 25, 50, 75, 100] },
    ],
    series: [
      {},
      { label: "success", stroke: "#2ca02c", width: 0, paths: () => null, points: { show: true, size: 6, fill: "#2ca02c", stroke: "#2ca02c" } },
      { label: "failure", stroke: "#d62728", width: 0, paths: () => null, points: { show: true, size: 6, fill: "#d62728", stroke: "#d62728" } },
      { label: "overall", stroke: "#555", width: 2, points: { show: false } },
      { label: "last 20", stroke: "#1f6feb", width: 2.5, points: { show: false } },
      { label: "per block", stroke: "#2ca02c", width: 0, paths: () => null, points: { show: true, size: 5, fill: "#fff", stroke: "#2ca02c", width: 1.5 } },
    ],
  });
  const last = outcomes[outcomes.length - 1];
  const failures = outcomes.filter((o) => !o.success).map((o) => o.n);
  const description = last
    ? `${outcomes.length} execution${outcomes.length === 1 ? "" : "s"}: ${pct(last.overall_rate)} overall, ${pct(last.last20_rate)} over the last 20. ` +
      (failures.length === 0
        ? "None failed."
        : `${failures.length} failed${failures.length <= 10 ? ` (executions ${failures.join(", ")})` : `, the last 10 at executions ${failures.slice(-10).join(", ")}`}.`)
    : "No executions yet.";
  const rows = block > 1 ? [] : outcomes.slice(-20);
  return (
    <div className="plot-wrap" data-testid="success-plot" data-block={block}>
      <Chart build={build} data={data} height={height} label={label} description={description} />
      {block > 1 && (
        <p className="muted small" data-testid="success-blocks">
          Over {DOTS_UP_TO} executions: each dot is the share of successes in a block of {block} executions.
        </p>
      )}
      {outcomes.length > 0 && (
        <PlotTable
          caption={block > 1 ? `Success per block of ${block} executions` : "The last 20 executions"}
          head={block > 1 ? ["Executions", "Success"] : ["Execution", "Outcome", "Overall", "Last 20"]}
          rows={
            block > 1
              ? blocks.map((b) => [`${b.first}–${b.last}`, pct(b.rate)])
              : rows.map((o) => [String(o.n), o.success ? "success" : "failed", pct(o.overall_rate), pct(o.last20_rate)])
          }
          testid="success-table"
        />
      )}
    </div>
  );
}
