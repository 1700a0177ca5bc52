/**
 * A mapping of several coordinates (issue 15): what it is (n coordinates from m signals), how well
 * its estimate is known (the fit, the expected error per coordinate), the estimate as slices and,
 * for n = 2, in the plane with the tuples; its corrective loops with each one's path; its tuples.
 */
import { useState } from "react";
import { allPages, api, messageOf, type NdFunction, type NdLoop, type NdMapping, type NdTuple } from "../api/client";
import { PlanePlot, SliceChart } from "../components/NdPlots";
import { Loading, Notice, Stat, useShowMore } from "../components/ui";
import { median, ndShape, qty, sig, sourceInfo, unitSymbol, when } from "../format";
import { useLiveRefresh, useResource } from "../hooks";
import { NdReferenceForm } from "./NdReferenceForm";

interface Loaded {
  m: NdMapping;
  fn: NdFunction | null;
  fnError: string | null;
  loops: NdLoop[];
  tuples: NdTuple[];
}

async function load(id: number, signal: AbortSignal): Promise<Loaded> {
  const m = await api("get_nd_mapping", { path: { mapping_id: id }, signal });
  const [fn, loops, tuples] = await Promise.all([
    api("get_nd_function", { path: { mapping_id: id }, query: { points: 41, grid: 25 }, signal }).then(
      (f) => ({ f, e: null }),
      (e) => ({ f: null, e: messageOf(e) }),
    ),
    allPages((q) => api("list_nd_loops", { path: { mapping_id: id }, query: q, signal })),
    allPages((q) => api("list_nd_tuples", { path: { mapping_id: id }, query: { ...q, include_inactive: true }, signal })),
  ]);
  return { m, fn: fn.f, fnError: fn.e, loops, tuples };
}

const FIT_WORDS: Record<string, string> = {
  rbf: "a thin-plate RBF through the tuples",
  lwlr: "locally weighted linear fits",
  initial: "the first guess (straight lines through the reference)",
};

const STATUS_WORDS: Record<string, string> = { running: "running", aligned: "aligned", gave_up: "gave up", aborted: "aborted" };

/** A vector in its coordinates' units: "x +1.2 mm, y −0.4 mm". */
function vec(v: number[] | null | undefined, names: { name: string; unit: string }[]): string {
  if (!v) return "–";
  return v.map((a, i) => `${names[i]?.name ?? i + 1} ${qty(a, names[i]?.unit ?? "")}`).join(", ");
}

function sigvec(v: number[] | null | undefined): string {
  return v ? v.map((a) => sig(a)).join(", ") : "–";
}

/** The expected error of coordinate j over all slices (median, and at the reference). */
export function expectedError(fn: NdFunction, j: number): { median: number | null; atRef: number | null } {
  const all: number[] = [];
  let atRef: number | null = null;
  fn.slices.forEach((s) => {
    for (const v of s.expected_error[j] ?? []) if (v != null && Number.isFinite(v)) all.push(v);
  });
  const s0 = fn.slices[0];
  if (s0) {
    let best = Infinity;
    s0.x.forEach((x, i) => {
      const v = s0.expected_error[j]?.[i];
      if (Math.abs(x) < best && v != null) {
        best = Math.abs(x);
        atRef = v;
      }
    });
  }
  return { median: median(all), atRef };
}

export function NdMappingPage({ id }: { id: number }) {
  const data = useResource((signal) => load(id, signal), [id]);
  const [chosen, setChosen] = useState<number | null>(null);
  useLiveRefresh(data.reload, (ev) => ev.kind.startsWith("nd_"), 250);
  const loops = data.data ? [...data.data.loops].sort((a, b) => b.number - a.number) : [];
  const shownId = chosen ?? loops[0]?.id ?? null;
  const loop = useResource((signal) => (shownId == null ? Promise.resolve(null) : api("get_nd_loop", { path: { loop_id: shownId }, signal })), [shownId, data.data]);

  if (data.error && !data.data) return <Notice kind="error">{messageOf(data.error)}</Notice>;
  if (!data.data) return <Loading what="Loading the mapping" />;
  const { m, fn, fnError, tuples } = data.data;
  const coords = m.coordinates;
  const shownLoop = loop.data && loop.data.id === shownId ? loop.data : (loops.find((l) => l.id === shownId) ?? null);

  return (
    <div className="nd-mapping-page" data-testid="nd-mapping-page">
      <header className="page-head">
        <div>
          <div className="crumbs">
            <a href="#/mappings" data-nav="">
              Mappings
            </a>{" "}
            /
          </div>
          <h1>
            {m.name} <span className="chip nd" data-testid="nd-shape">{ndShape(m.n, m.m)}</span>{" "}
            <span className={`chip ${m.motion_alters_signal ? "loop" : "est"}`}>{m.motion_alters_signal ? "Corrective loop" : "Estimate"}</span>
          </h1>
          <p className="facts">
            In the <b>{m.task_frame}</b> frame, cell <b>{m.cell}</b>.{" "}
            {coords.map((c, i) => (
              <span key={c.name}>
                {i > 0 && " · "}
                <b>{c.name}</b> {qty(c.range_lo, c.unit)} … {qty(c.range_hi, c.unit)}, tolerance ±{qty(c.tolerance, c.unit, { sign: false })}
                {c.tolerance_source === "derived" && " (derived)"}
              </span>
            ))}
          </p>
          <p className="facts">
            Signals:{" "}
            {m.signals.map((s, i) => (
              <span key={s.name}>
                {i > 0 && " · "}
                <b>{s.name}</b> = <code>{s.expression}</code>, noise band ±{sig(s.noise_band, false)}
                {s.unit ? ` ${s.unit}` : ""}
              </span>
            ))}
          </p>
          {m.description && <p className="muted">{m.description}</p>}
        </div>
        <div className="head-side">
          {m.reference ? (
            <div className="ref-box" data-testid="nd-reference">
              <div className="muted small">Reference</div>
              <div>
                p_ref <b>{m.reference.pose.map((p, i) => qty(p, coords[i]?.unit ?? "", { sign: false })).join(", ")}</b>
              </div>
              <div className="muted small">recorded {when(m.reference.recorded_at)}</div>
            </div>
          ) : (
            <div className="ref-box warn" data-testid="nd-reference">
              No reference yet
            </div>
          )}
        </div>
      </header>
      {!m.reference && !m.deleted_at && (
        <section className="card" aria-labelledby="nd-ref-h">
          <h2 id="nd-ref-h">First: record the reference</h2>
          <p>
            Before the robot can ask for corrections, ChangeCal needs to know what “no change” looks like. A controller records it with{" "}
            <code>POST /api/v1/nd-mappings/{m.id}/reference</code>; or here:
          </p>
          <NdReferenceForm m={m} onRecorded={data.reload} />
        </section>
      )}
      {m.deleted_at && <Notice kind="warn">This mapping was deleted on {when(m.deleted_at)}. Its history stays readable; nothing new is learned.</Notice>}

      {fn ? (
        <>
          <section className="card" aria-labelledby="nd-known">
            <h2 id="nd-known">How well the function is known</h2>
            <p data-testid="nd-fit">
              The estimate is {FIT_WORDS[fn.fit.method] ?? fn.fit.method}
              {fn.fit.method === "initial" ? "" : `, from ${fn.fit.tuples_used} tuples`}.{" "}
              {!fn.fit.enough_tuples && `It needs ${fn.fit.tuples_needed} tuples (n + 2) to learn; it has ${fn.fit.tuples_used}. `}
              <span className="muted">{fn.fit.reason}</span>
            </p>
            <div className="stats-row" data-testid="nd-expected-errors">
              {coords.map((c, j) => {
                const e = expectedError(fn, j);
                const cv = fn.fit.cv_rms?.[j];
                const ok = e.atRef != null && e.atRef <= c.tolerance;
                return (
                  <Stat
                    key={c.name}
                    testid={`nd-error-${c.name}`}
                    label={`Expected error of ${c.name} at the reference`}
                    value={e.atRef == null ? "–" : `±${qty(e.atRef, c.unit, { sign: false })}`}
                    sub={
                      <>
                        {ok ? "within" : "outside"} the tolerance ±{qty(c.tolerance, c.unit, { sign: false })} · median along the slices ±
                        {qty(e.median, c.unit, { sign: false })}
                        {cv != null && <> · cross-validated ±{qty(cv, c.unit, { sign: false })}</>}
                      </>
                    }
                  />
                );
              })}
              <Stat label="Tuples in use" value={fn.fit.tuples_used} sub={`of ${m.active_tuples} active · needs ${fn.fit.tuples_needed}`} testid="nd-tuples-used" />
              <Stat label="Corrective loops" value={loops.length} sub={`${loops.filter((l) => l.status === "aligned").length} aligned`} />
            </div>
          </section>

          <section className="card" aria-labelledby="nd-slices">
            <h2 id="nd-slices">The estimate, one coordinate at a time</h2>
            <p className="muted small">{fn.note}</p>
            <div className="plots nd-slices">
              {fn.slices.map((s, k) => (
                <div key={s.coordinate}>
                  <h3>Along {s.coordinate}</h3>
                  <SliceChart fn={fn} k={k} />
                </div>
              ))}
            </div>
          </section>

          {fn.grid && (
            <section className="card" aria-labelledby="nd-plane-h">
              <h2 id="nd-plane-h">
                The plane of {coords[0].name} and {coords[1].name}
              </h2>
              <p className="muted small">
                Where each signal reads the same, as contour lines of the estimate; the tuples where they were learned;
                {shownLoop ? ` the path of corrective loop #${shownLoop.number}: the correction made before each reading, from the reference (0) to where it ended.` : " a corrective loop's path once there is one."}
              </p>
              <PlanePlot fn={fn} loop={shownLoop} />
            </section>
          )}
        </>
      ) : (
        <Notice kind="warn" title="The estimate cannot be shown">
          {fnError}
        </Notice>
      )}

      <section className="card" aria-labelledby="nd-loops-h" data-testid="nd-loops">
        <h2 id="nd-loops-h">Corrective loops</h2>
        {loops.length === 0 ? (
          <p className="muted">No corrective loop yet. The controller starts one with the readings after the grasp; each step is a move vector.</p>
        ) : (
          <>
            <div className="table-scroll" role="region" aria-label="Corrective loops" tabIndex={0}>
              <table className="table compact">
                <thead>
                  <tr>
                    <th scope="col">Loop</th>
                    <th scope="col">Status</th>
                    <th scope="col" className="num">
                      Moves
                    </th>
                    <th scope="col">Displacement measured</th>
                    <th scope="col" className="num">
                      Tuples learned
                    </th>
                    <th scope="col">First Jacobian from</th>
                    <th scope="col">Started</th>
                    <th scope="col">
                      <span className="sr-only">Path</span>
                    </th>
                  </tr>
                </thead>
                <tbody>
                  {loops.map((l) => (
                    <tr key={l.id} className={l.id === shownId ? "current" : ""} data-loop-row={l.number}>
                      <td>#{l.number}</td>
                      <td>
                        <span className={`tag ${l.status === "aligned" ? "ok" : l.status === "running" ? "" : "warn"}`}>{STATUS_WORDS[l.status] ?? l.status}</span>
                      </td>
                      <td className="num">{l.moves}</td>
                      <td>{l.status === "aligned" ? vec(l.correction, coords) : "–"}</td>
                      <td className="num">
                        {l.tuples_learned}
                        {l.tuples_dropped > 0 && <span className="muted"> ({l.tuples_dropped} dropped)</span>}
                      </td>
                      <td>{l.jacobian_source === "estimate" ? "the estimate" : "the first guess"}</td>
                      <td>{when(l.created_at)}</td>
                      <td>
                        <button type="button" className="btn small" data-nav="" aria-pressed={l.id === shownId} onClick={() => setChosen(l.id)}>
                          {l.id === shownId ? "Shown" : "Show its path"}
                        </button>
                      </td>
                    </tr>
                  ))}
                </tbody>
              </table>
            </div>
            {shownLoop && <LoopSteps loop={shownLoop} m={m} />}
          </>
        )}
      </section>

      {m.reference && !m.deleted_at && (
        <details className="card advanced" data-testid="nd-reference-again">
          <summary>Record the reference again</summary>
          <NdReferenceForm m={m} onRecorded={data.reload} />
        </details>
      )}

      <section className="card" aria-labelledby="nd-tuples-h">
        <h2 id="nd-tuples-h">Tuples</h2>
        <TuplesTable tuples={tuples} m={m} loopNumber={new Map(loops.map((l) => [l.id, l.number]))} />
      </section>
    </div>
  );
}

function LoopSteps({ loop, m }: { loop: NdLoop; m: NdMapping }) {
  const coords = m.coordinates;
  return (
    <div className="nd-loop" data-testid="nd-loop-steps" data-loop={loop.id}>
      <h3>
        Loop #{loop.number}, step by step
      </h3>
      <p className="small">
        {loop.message ?? (loop.status === "running" ? "Waiting for the readings after the move." : "")}
        {loop.reason && <span className="muted"> ({loop.reason.replace(/_/g, " ")})</span>}
        {loop.unwinding && <span className="muted"> {loop.unwinding.message}</span>}
      </p>
      <div className="table-scroll" role="region" aria-label={`Loop #${loop.number}'s steps`} tabIndex={0}>
        <table className="table compact">
          <thead>
            <tr>
              <th scope="col" className="num">
                Reading
              </th>
              <th scope="col">Correction made so far</th>
              <th scope="col">Signals ({m.signals.map((s) => s.name).join(", ")})</th>
              <th scope="col">Move told</th>
              <th scope="col">How</th>
            </tr>
          </thead>
          <tbody>
            {loop.steps.map((s) => (
              <tr key={s.k}>
                <td className="num">{s.k}</td>
                <td>{vec(s.correction, coords)}</td>
                <td className="mono">{sigvec(s.signal)}</td>
                <td>{s.move ? vec(s.move, coords) : <span className="muted">none: {loop.status === "running" ? "waiting" : "done"}</span>}</td>
                <td className="muted">{s.method ?? "–"}</td>
              </tr>
            ))}
          </tbody>
        </table>
      </div>
    </div>
  );
}

function TuplesTable({ tuples, m, loopNumber }: { tuples: NdTuple[]; m: NdMapping; loopNumber: Map<number, number> }) {
  const [shown, more] = useShowMore(100);
  if (!tuples.length)
    return <p className="muted">No tuple yet. Corrective loops learn them (one per move, unwound at the end); a search or a person's guidance adds them too.</p>;
  const rows = [...tuples].reverse();
  return (
    <>
      <div className="table-scroll" role="region" aria-label="Tuples" tabIndex={0}>
        <table className="table compact" data-testid="nd-tuples-table">
          <thead>
            <tr>
              <th scope="col" className="num">
                #
              </th>
              {m.coordinates.map((c) => (
                <th key={c.name} scope="col" className="num">
                  {c.name} ({unitSymbol(c.unit)})
                </th>
              ))}
              {m.signals.map((s) => (
                <th key={s.name} scope="col" className="num">
                  {s.name}
                  {s.unit ? ` (${s.unit})` : ""}
                </th>
              ))}
              <th scope="col">Source</th>
              <th scope="col">Learned</th>
            </tr>
          </thead>
          <tbody>
            {rows.slice(0, shown).map((t) => (
              <tr key={t.id} className={t.active ? "" : "inactive"} data-tuple-row={t.id}>
                <td className="num">{t.id}</td>
                {t.x.map((v, i) => (
                  <td key={`x${i}`} className="num">
                    {qty(v, m.coordinates[i]?.unit ?? "")}
                  </td>
                ))}
                {t.s.map((v, i) => (
                  <td key={`s${i}`} className="num">
                    {sig(v)}
                  </td>
                ))}
                <td>
                  <span className="dot" style={{ background: sourceInfo(t.source).colour }} /> {sourceInfo(t.source).label}
                  {t.loop_id != null && <span className="muted"> · loop #{loopNumber.get(t.loop_id) ?? t.loop_id}</span>}
                  {!t.active && <span className="muted"> · discarded</span>}
                </td>
                <td>{when(t.created_at)}</td>
              </tr>
            ))}
          </tbody>
        </table>
      </div>
      {more(rows.length)}
    </>
  );
}
