// Sensors: the tracked offset of each physical sensor a mapping reads, its history, and an
// operator's reset / undo. The offsets come from reference readings a controller posts for the
// cell (POST /cells/{cell}/reference-readings); they apply to every mapping of the cell.
import { useMemo, useRef, useState, type ReactNode } from "react";
import uPlot from "uplot";
import { ApiError, api, messageOf, type Mapping, type Schemas } from "../api/client";
import { num, parseNumber, sig, when } from "../format";
import { useCan, useLiveRefresh, useResource } from "../hooks";
import { Chart, type ChartOptions } from "./Chart";
import { Notice, WriteButton } from "./ui";

type Sensor = Schemas["SensorPublic"];
type SensorUpdate = Schemas["SensorUpdatePublic"];

/** Updates fetched per sensor (the plot and the table show them). */
const HISTORY = 200;

const KINDS: Record<string, string> = {
  reading: "Reference reading",
  reset: "Reset by an operator",
  undo: "Reset undone",
  applied: "Proposal applied by an operator",
  dismissed: "Proposal dismissed by an operator",
};

const kindText = (k: string) => KINDS[k] ?? k;

/** "±15.0" (sensor units) */
const pm = (v: number) => `±${sig(v, false)}`;

/** Whether the newest reset is not undone yet (the service undoes resets newest first). */
export function canUndo(history: Pick<SensorUpdate, "kind">[]): boolean {
  let undone = 0;
  for (const u of history) {
    if (u.kind === "undo") undone++;
    else if (u.kind === "reset") {
      if (undone === 0) return true;
      undone--;
    }
  }
  return false;
}

function flags(u: SensorUpdate): string[] {
  const out: string[] = [];
  if (u.step) out.push("taken as a step of the sensor");
  else if (u.outlier) out.push("outlier");
  if (u.capped) out.push("held at the automatic bound");
  return out;
}

function Fact({ label, children, sub, testid, big }: { label: string; children: ReactNode; sub?: ReactNode; testid?: string; big?: boolean }) {
  return (
    <div className={`sensor-fact${big ? " big" : ""}`} data-testid={testid}>
      <div className="sensor-fact-label">{label}</div>
      <div className="sensor-fact-value">{children}</div>
      {sub && <div className="sensor-fact-sub">{sub}</div>}
    </div>
  );
}

const AXIS = { stroke: "#444", grid: { stroke: "#e6e8eb", width: 1 }, ticks: { stroke: "#ccc", width: 1 } };
const FONT = "12px system-ui, sans-serif";
const APPLIED = "#1f6feb";
const ESTIMATE = "#d9730d";
const BOUND = "rgba(31,111,235,0.08)";

/** Applied offset (a step line) and the estimate ± σ over the sensor's updates, oldest first. */
function OffsetPlot({ sensor, updates }: { sensor: Sensor; updates: SensorUpdate[] }) {
  const [cursor, setCursor] = useState<number | null>(null);
  const now = useRef(sensor);
  now.current = sensor;
  const data = useMemo<uPlot.AlignedData>(
    () => [
      updates.map((_, i) => i + 1),
      updates.map((u) => u.applied),
      updates.map((u) => u.estimate),
      updates.map((u) => u.estimate - u.estimate_sigma),
      updates.map((u) => u.estimate + u.estimate_sigma),
    ],
    [updates],
  );
  const build = (): ChartOptions => ({
    legend: { show: false },
    cursor: { drag: { x: false, y: false }, points: { size: 7 } },
    scales: {
      x: { time: false, range: (_u, lo, hi) => [Math.min(lo, 1) - 0.5, Math.max(hi, 2) + 0.5] },
      y: {
        range: (_u, lo, hi) => {
          const { decided_offset: d, max_step: m } = now.current;
          const a = Math.min(lo, 0, m != null ? d - m : 0);
          const b = Math.max(hi, 0, m != null ? d + m : 0);
          const pad = Math.max((b - a) * 0.12, 1);
          return [a - pad, b + pad];
        },
      },
    },
    axes: [
      { ...AXIS, font: FONT, labelFont: FONT, label: "Update (oldest → newest)", incrs: [1, 2, 5, 10, 20, 50, 100, 200, 500] },
      { ...AXIS, font: FONT, labelFont: FONT, label: "Offset (sensor units)", size: 56 },
    ],
    series: [
      {},
      { label: "applied offset", stroke: APPLIED, width: 2.5, points: { show: true, size: 5, fill: APPLIED, stroke: APPLIED }, paths: stepped },
      { label: "estimate", stroke: ESTIMATE, width: 1.5, points: { show: true, size: 5, fill: ESTIMATE, stroke: ESTIMATE } },
      { label: "−σ", stroke: "rgba(217,115,13,0.25)", width: 1, points: { show: false } },
      { label: "+σ", stroke: "rgba(217,115,13,0.25)", width: 1, points: { show: false } },
    ],
    bands: [{ series: [4, 3], fill: "rgba(217,115,13,0.14)" }],
    hooks: {
      drawClear: [
        (u) => {
          // today's automatic bound: decided offset ± max_step
          const { decided_offset: d, max_step: b } = now.current;
          if (b == null) return;
          const top = u.valToPos(d + b, "y", true);
          const bottom = u.valToPos(d - b, "y", true);
          const y0 = Math.max(u.bbox.top, Math.min(top, bottom));
          const y1 = Math.min(u.bbox.top + u.bbox.height, Math.max(top, bottom));
          if (y1 <= y0) return;
          u.ctx.save();
          u.ctx.fillStyle = BOUND;
          u.ctx.fillRect(u.bbox.left, y0, u.bbox.width, y1 - y0);
          u.ctx.restore();
        },
      ],
      setCursor: [
        (u) => {
          const i = u.cursor.idx;
          setCursor(i == null || u.cursor.left == null || u.cursor.left < 0 ? null : i);
        },
      ],
    },
  });
  const u = cursor != null ? updates[cursor] : undefined;
  return (
    <div className="plot-wrap sensor-plot" data-testid="sensor-plot">
      <Chart
        build={build}
        data={data}
        height={190}
        rebuild={sensor.channel}
        label={`Applied offset and estimate of ${sensor.channel} over its last ${updates.length} updates; the table below lists them.`}
      />
      <div className="legend" aria-hidden="true">
        <span>
          <span className="line" style={{ background: APPLIED }} /> applied offset
        </span>
        <span>
          <span className="dot" style={{ background: ESTIMATE }} /> estimate
        </span>
        <span>
          <span className="swatch" style={{ background: "rgba(217,115,13,0.22)" }} /> ± σ
        </span>
        {sensor.max_step != null && (
          <span>
            <span className="swatch" style={{ background: "rgba(31,111,235,0.16)" }} /> applied by itself (now: {sig(sensor.decided_offset - sensor.max_step)} …{" "}
            {sig(sensor.decided_offset + sensor.max_step)})
          </span>
        )}
      </div>
      <div className="plot-readout" aria-hidden="true">
        {u ? (
          <>
            {when(u.at)} · {kindText(u.kind)}: estimate <b>{sig(u.estimate)}</b> ± {num(u.estimate_sigma)}, applied <b>{sig(u.applied)}</b>
            {flags(u).length ? ` (${flags(u).join(", ")})` : ""}
          </>
        ) : (
          <>Point at an update to read it.</>
        )}
      </div>
    </div>
  );
}

/** The applied offset holds until the next update: a step line. */
const stepped = uPlot.paths.stepped!({ align: 1 });

function HistoryTable({ updates }: { updates: SensorUpdate[] }) {
  return (
    <details className="sensor-history" data-testid="sensor-history">
      <summary>All {updates.length} updates as a table</summary>
      <div className="table-scroll scroll-box" tabIndex={0} role="region" aria-label="Offset updates">
        <table className="table compact sticky">
          <caption className="muted small">Newest first. Offsets in sensor units.</caption>
          <thead>
            <tr>
              <th>When</th>
              <th>What</th>
              <th className="num">Reading</th>
              <th className="num">Estimate ± σ</th>
              <th className="num">Applied</th>
              <th>Notes</th>
            </tr>
          </thead>
          <tbody>
            {updates.map((u) => (
              <tr key={u.id} data-kind={u.kind}>
                <td className="nowrap">{when(u.at)}</td>
                <td>
                  {kindText(u.kind)}
                  <div className="muted small">{u.actor}</div>
                </td>
                <td className="num">{u.reading != null ? num(u.reading) : "–"}</td>
                <td className="num nowrap">
                  {sig(u.estimate)} ± {num(u.estimate_sigma)}
                </td>
                <td className="num nowrap">
                  {sig(u.applied)}
                  {u.applied !== u.applied_before && <div className="muted small">was {sig(u.applied_before)}</div>}
                </td>
                <td>{[...flags(u), u.note ? `“${u.note}”` : ""].filter(Boolean).join("; ") || <span className="muted">–</span>}</td>
              </tr>
            ))}
          </tbody>
        </table>
      </div>
    </details>
  );
}

type Mode = "reset" | "undo";

/** One sensor: the offsets, the bound, whether it waits for an operator, the plot, reset / undo. */
function SensorCard({ sensor: s, mapping, onChanged }: { sensor: Sensor; mapping: Mapping; onChanged: () => void }) {
  const can = useCan("operator");
  const [mode, setMode] = useState<Mode | null>(null);
  const [reason, setReason] = useState("");
  const [value, setValue] = useState("");
  const [busy, setBusy] = useState(false);
  const [error, setError] = useState<string | null>(null);
  const [done, setDone] = useState<string | null>(null);
  const updates = useMemo(() => [...s.history].reverse(), [s.history]);
  const undoable = canUndo(s.history);
  const bound = s.max_step;

  async function submit() {
    if (!mode) return;
    setBusy(true);
    setError(null);
    const before = s.offset;
    try {
      const path = { cell: s.cell, channel: s.channel };
      let out: Sensor;
      if (mode === "reset") {
        const v = parseNumber(value);
        if (typeof v === "string") {
          setError(`“${v}” is not a number`);
          return;
        }
        out = await api("reset_sensor", { path, body: { offset: v ?? 0, reason: reason.trim() } });
        setDone(`Reset: ${s.channel}'s offset is now ${sig(out.offset)} (was ${sig(before)}). “Undo the reset” brings the previous state back.`);
      } else {
        out = await api("undo_sensor_reset", { path, body: { reason: reason.trim() } });
        setDone(`Reset undone: ${s.channel}'s offset is ${sig(out.offset)} again (was ${sig(before)}).`);
      }
      setMode(null);
      setReason("");
      setValue("");
      onChanged();
    } catch (e) {
      setError(e instanceof ApiError && e.status === 409 ? `Nothing to undo: ${e.detail}` : messageOf(e));
    } finally {
      setBusy(false);
    }
  }

  return (
    <article
      className={`sensor${s.needs_operator ? " waits" : ""}`}
      data-testid="sensor"
      data-channel={s.channel}
      data-offset={s.offset}
      data-estimate={s.estimate}
      data-needs-operator={s.needs_operator}
    >
      <div className="sensor-head">
        <h3>
          Sensor <code>{s.channel}</code>
        </h3>
        {s.needs_operator ? (
          <span className="badge wait" data-testid="sensor-waits">
            waits for an operator
          </span>
        ) : (
          <span className="badge ok">followed by itself</span>
        )}
        <span className="muted small">
          {s.readings} reference reading{s.readings === 1 ? "" : "s"}
          {s.outliers ? ` · ${s.outliers} outlier${s.outliers === 1 ? "" : "s"}` : ""}
          {s.steps ? ` · ${s.steps} step${s.steps === 1 ? "" : "s"}` : ""}
          {s.last_reading_at ? ` · last ${when(s.last_reading_at)}` : ""}
        </span>
      </div>
      <div className="sensor-body">
        <div>
          <div className="sensor-facts">
            <Fact label="Applied offset" testid="sensor-offset" big sub={`used by every mapping of cell ${s.cell} that reads it`}>
              {sig(s.offset)}
            </Fact>
            <Fact label="Estimate" testid="sensor-estimate" big sub="from the reference readings">
              {sig(s.estimate)} <span className="muted">± {num(s.sigma)}</span>
            </Fact>
            <Fact label="Decided offset" testid="sensor-decided" sub="what a person last set or accepted">
              {sig(s.decided_offset)}
            </Fact>
            <Fact label="Automatic bound" testid="sensor-bound" sub={bound != null ? <>from {sig(s.decided_offset - bound)} to {sig(s.decided_offset + bound)}</> : undefined}>
              {bound != null ? pm(bound) : <span className="muted">none</span>}
            </Fact>
          </div>
          <p className="sensor-explain small">
            {bound != null ? (
              <>
                ChangeCal applies up to {pm(bound)} from the decided offset by itself (and at most that much in one update); a larger change waits
                for an operator.
              </>
            ) : (
              <>No mapping reads this sensor any more, so ChangeCal applies no change by itself.</>
            )}{" "}
            Offsets are in sensor units.
          </p>
          {s.needs_operator && (
            <Notice kind="warn" title="Waits for an operator">
              <span data-testid="sensor-waits-text">
                The estimate is {sig(s.estimate)}, beyond what ChangeCal applies by itself: {sig(s.offset)} is applied, the rest ({sig(s.pending)}) waits.
                An operator decides on the mapping's drift warning
                {mapping.drift ? " above" : ""}, or resets the sensor here.
              </span>{" "}
              {mapping.drift && (
                <button
                  type="button"
                  className="btn small link"
                  data-nav=""
                  onClick={() => document.querySelector<HTMLElement>('[data-testid="drift-banner"]')?.scrollIntoView({ behavior: "smooth", block: "start" })}
                >
                  Go to the drift warning ↑
                </button>
              )}
            </Notice>
          )}
        </div>
        <div className="sensor-side">
          <OffsetPlot sensor={s} updates={updates} />
        </div>
      </div>
      <HistoryTable updates={s.history} />
      {done && (
        <Notice kind="ok">
          <span data-testid="sensor-done">{done}</span>{" "}
          <button className="btn small link" data-nav="" onClick={() => setDone(null)}>
            OK
          </button>
        </Notice>
      )}
      <div className="actions">
        <WriteButton
          className="btn small"
          onClick={() => {
            setMode("reset");
            setError(null);
          }}
          data-testid="sensor-reset"
          title="Set the offset back to 0 (or to a measured value), with a reason; the tracker starts afresh"
          aria-expanded={mode === "reset"}
        >
          Reset…
        </WriteButton>
        <WriteButton
          className="btn small"
          onClick={() => {
            setMode("undo");
            setError(null);
          }}
          disabled={!undoable}
          data-testid="sensor-undo"
          title={undoable ? "Bring back the offset and the tracker as they were before the last reset" : "No reset to undo"}
          aria-expanded={mode === "undo"}
        >
          Undo reset…
        </WriteButton>
      </div>
      {mode && (
        <form
          className="sensor-form"
          data-testid="sensor-form"
          data-mode={mode}
          onSubmit={(e) => {
            e.preventDefault();
            void submit();
          }}
        >
          {mode === "reset" && (
            <div className="sensor-form-row">
              <label htmlFor={`sensor-value-${s.channel}`} className="field-label">
                Set the offset to
              </label>
              <input
                id={`sensor-value-${s.channel}`}
                className="sensor-value"
                inputMode="decimal"
                value={value}
                placeholder="0"
                disabled={!can}
                data-write=""
                onChange={(e) => setValue(e.target.value)}
                data-testid="sensor-reset-value"
              />
              <span className="muted small">sensor units; empty: 0, the reading at the reference pose again</span>
            </div>
          )}
          <label htmlFor={`sensor-reason-${s.channel}`} className="field-label">
            {mode === "reset" ? "Why reset the sensor?" : "Why undo the reset?"}
          </label>
          <div className="row">
            <input
              id={`sensor-reason-${s.channel}`}
              value={reason}
              maxLength={2000}
              disabled={!can}
              data-write=""
              placeholder={mode === "reset" ? "e.g. a new sensor was fitted" : "e.g. the wrong sensor was reset"}
              onChange={(e) => setReason(e.target.value)}
              data-testid="sensor-reason"
            />
            <WriteButton type="submit" className="btn primary small" busy={busy} data-testid="sensor-confirm">
              {mode === "reset" ? "Reset the offset" : "Undo the reset"}
            </WriteButton>
            <button type="button" className="btn small" data-nav="" onClick={() => setMode(null)}>
              Cancel
            </button>
          </div>
          <div className="muted small">
            {mode === "reset"
              ? `Every mapping of cell ${s.cell} that reads ${s.channel} uses the new offset from the next request on; the reset is kept in the history with your reason.`
              : "The offset, the decided offset and the tracker return to how they were before the last reset."}
          </div>
          {error && <div className="field-error">{error}</div>}
        </form>
      )}
    </article>
  );
}

/** The tracked sensors of the mapping's cell that this mapping reads. ``show="tracked"`` (the
 * mapping page's top): the panel, only once a sensor it reads is tracked (tracking is opt-in:
 * nothing changes until a controller posts reference readings). ``show="hint"`` (the Reference
 * tab): only while none is, how to start. */
export function Sensors({ mapping, onChanged, show = "tracked" }: { mapping: Mapping; onChanged?: () => void; show?: "tracked" | "hint" }) {
  const cell = mapping.cell;
  const list = useResource(
    (signal) =>
      api("list_sensors", { path: { cell }, query: { history: HISTORY }, signal }).catch((e) => {
        if (e instanceof ApiError && e.status === 404) return [] as Sensor[]; // a cell nothing was posted for yet
        throw e;
      }),
    [cell],
  );
  useLiveRefresh(
    list.reload,
    (ev) => ev.mapping_id === mapping.id ? ev.kind.startsWith("sensor.") || ev.kind.startsWith("drift.") : ev.kind.startsWith("sensor.") && ev.data?.cell === cell,
  );
  const mine = (list.data ?? []).filter((s) => s.mappings.includes(mapping.id));
  const changed = () => {
    list.reload();
    onChanged?.();
  };

  if (show === "hint") {
    if (!list.data || mine.length > 0) return null;
    return (
      <section className="card sensors" data-testid="sensors-hint" data-cell={cell}>
        <h2>Sensor offsets</h2>
        <p className="muted" data-testid="sensors-empty">
          <b>No reference readings yet for this cell's sensors.</b> A controller posts them to{" "}
          <code>POST /api/v1/cells/{cell}/reference-readings</code> while the part stands at a known pose (the reference); ChangeCal then tracks
          each sensor's offset and applies it to every mapping of the cell, within a bound; a larger change waits for an operator.
        </p>
      </section>
    );
  }
  if (!list.error && (!list.data || mine.length === 0)) return null;
  return (
    <section className="card sensors" data-testid="sensors" data-cell={cell} data-sensors={mine.length}>
      <h2>
        Sensors of cell <code>{cell}</code> this mapping reads {list.data && <span className="count">{mine.length}</span>}
      </h2>
      {list.error ? (
        <Notice kind="error">{messageOf(list.error)}</Notice>
      ) : (
        mine.map((s) => <SensorCard key={s.id} sensor={s} mapping={mapping} onChanged={changed} />)
      )}
    </section>
  );
}
