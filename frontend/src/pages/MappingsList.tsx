import { useEffect, useRef, useState } from "react";
import { allMappings, api, messageOf, type ChangeFunction, type Mapping, type Stats } from "../api/client";
import { Loading, Notice, WriteButton } from "../components/ui";
import { VerdictChip } from "../components/Verdict";
import { caseShort, coordinateLabel, median, num, pct, qty, when } from "../format";
import { go, useEvents, useLiveRefresh, useResource } from "../hooks";
import { NdMappingsSection } from "./NdMappingsSection";

interface Row {
  m: Mapping;
  fn: ChangeFunction | null;
  stats: Stats | null;
}

async function loadRow(m: Mapping, signal?: AbortSignal): Promise<Row> {
  const [fn, stats] = await Promise.all([
    api("get_change_function", { path: { mapping_id: m.id }, query: { points: 240 }, signal }).catch(() => null),
    api("get_stats", { path: { mapping_id: m.id }, signal }).catch(() => null),
  ]);
  return { m, fn, stats };
}

async function load(signal: AbortSignal): Promise<Row[]> {
  const mappings = await allMappings({ signal });
  return Promise.all(mappings.map((m) => loadRow(m, signal)));
}

/** Events that change which mappings the list holds (the whole list is read again); any other
 *  event of a mapping reads that mapping's row again, and only it. */
const LIST_EVENTS = new Set(["mapping.created", "mapping.deleted"]);

export function MappingsList() {
  const rows = useResource(load, []);
  const [fresh, setFresh] = useState<Map<number, Row>>(new Map());
  const pending = useRef<Set<number>>(new Set());
  const timer = useRef<number | undefined>(undefined);
  useLiveRefresh(() => {
    setFresh(new Map());
    rows.reload();
  }, (ev) => LIST_EVENTS.has(ev.kind) || ev.mapping_id == null, 250);
  useEvents(
    (ev) => {
      pending.current.add(ev.mapping_id as number);
      window.clearTimeout(timer.current);
      timer.current = window.setTimeout(async () => {
        const ids = [...pending.current];
        pending.current.clear();
        const got = await Promise.all(
          ids.map(async (id) => {
            try {
              return await loadRow(await api("get_mapping", { path: { mapping_id: id } }));
            } catch {
              return null; // gone meanwhile: the list event reloads the whole list
            }
          }),
        );
        setFresh((old) => {
          const next = new Map(old);
          for (const row of got) if (row) next.set(row.m.id, row);
          return next;
        });
      }, 250);
    },
    (ev) => !LIST_EVENTS.has(ev.kind) && ev.mapping_id != null,
  );
  useEffect(() => () => window.clearTimeout(timer.current), []);

  if (rows.error && !rows.data) return <Notice kind="error">{messageOf(rows.error)}</Notice>;
  if (!rows.data) return <Loading what="Loading the mappings" />;
  const shown = rows.data.map((row) => fresh.get(row.m.id) ?? row);
  return (
    <div className="mappings-page" data-testid="mappings-page">
      <header className="page-head">
        <div>
          <h1>Mappings</h1>
          <p className="muted">
            Each mapping turns one sensor signal into a correction for one coordinate of your cell, and learns from every cycle. The error to expect
            shrinks as the cell works.
          </p>
        </div>
        <div className="head-side">
          <WriteButton className="btn primary" onClick={() => go("mappings/new")} data-testid="new-mapping">
            + New mapping
          </WriteButton>
          <WriteButton className="btn" onClick={() => go("nd-mappings/new")} data-testid="new-nd-mapping" title="A mapping that learns several coordinates together from several signals">
            + Several coordinates
          </WriteButton>
        </div>
      </header>
      {shown.length === 0 ? (
        <Notice title="No mapping yet">
          Create one for each correction your robot should learn, e.g. where a part stopped on the belt (a translation, in mm) or how far it is
          turned (a rotation, in degrees). The paper's two mappings are offered as examples in the form.
        </Notice>
      ) : (
        <div className="table-scroll" tabIndex={0} role="region" aria-label="Mappings">
          <table className="table mappings" data-testid="mappings-table">
            <thead>
              <tr>
                <th>Mapping</th>
                <th title="The cell whose sensors the mapping's channels are: mappings of one cell share its sensors' offsets">Cell</th>
                <th>How it learns</th>
                <th>Reference</th>
                <th className="num">Learned points</th>
                <th className="num" title="Median of the expected error over the signal range, in the mapping's unit">
                  Expected error
                </th>
                <th className="num" title="Of the last 20 executions: right first time (attempts) or aligned with one motion (loops)">
                  Last 20
                </th>
                <th title="Is it good enough? The last 20 executions and the expected error against the tolerance">Verdict</th>
                <th className="num">Waiting for a person</th>
              </tr>
            </thead>
            <tbody>
              {shown.map(({ m, fn, stats }) => {
                const err = fn ? median(fn.expected_error.x) : null;
                const last = stats?.outcomes.slice(-20) ?? [];
                return (
                  <tr key={m.id} data-mapping-row={m.name} className="clickable" onClick={() => go(`mappings/${m.id}`)}>
                    <td>
                      <a href={`#/mappings/${m.id}`} data-nav="" onClick={(e) => e.stopPropagation()}>
                        <b>{m.name}</b>
                      </a>
                      {m.drift && (
                        <a
                          href={`#/mappings/${m.id}`}
                          className="badge drift"
                          data-testid="drift-badge"
                          title={m.drift.message}
                          onClick={(e) => e.stopPropagation()}
                        >
                          ⚠ drift {qty(m.drift.offset_x, m.unit)}
                        </a>
                      )}
                      <div className="muted small">
                        {coordinateLabel(m.coordinate)} · <code>{m.signal}</code> · ±{num(m.noise_band)} · {qty(m.range_lo, m.unit)} … {qty(m.range_hi, m.unit)}
                      </div>
                    </td>
                    <td data-col="cell">
                      <span className="cell-name" title={m.cell}>
                        {m.cell}
                      </span>
                    </td>
                    <td>
                      <span className={`chip ${m.motion_alters_signal ? "loop" : "est"}`}>{caseShort(m)}</span>
                    </td>
                    <td>
                      {m.reference ? (
                        <>
                          {qty(m.reference.position, m.unit, { sign: false })}
                          <div className="muted small">{when(m.reference.recorded_at)}</div>
                        </>
                      ) : (
                        <span className="tag warn">not recorded</span>
                      )}
                    </td>
                    <td className="num" data-col="tuples">
                      {m.active_tuples}
                    </td>
                    <td className="num" data-col="error">
                      {err == null ? "–" : `±${qty(err, m.unit, { sign: false })}`}
                      {fn?.initial && <div className="muted small">first guess</div>}
                    </td>
                    <td className="num" data-col="last20">
                      {stats?.last20_rate == null ? (
                        <span className="muted">no runs yet</span>
                      ) : (
                        <>
                          {pct(stats.last20_rate)}
                          <div className="muted small">
                            {last.filter((o) => o.success).length} of {last.length}
                          </div>
                        </>
                      )}
                    </td>
                    <td data-col="verdict">
                      <VerdictChip verdict={stats?.verdict} />
                    </td>
                    <td className="num" data-col="pending">
                      {m.pending_steps ? (
                        <a href="#/guidance" className="badge wait" onClick={(e) => e.stopPropagation()}>
                          {m.pending_steps} waiting
                        </a>
                      ) : (
                        <span className="muted">none</span>
                      )}
                    </td>
                  </tr>
                );
              })}
            </tbody>
          </table>
        </div>
      )}
      <p className="muted small">
        Expected error: the median, over the signal range, of how far a correction may be off, in the mapping's unit. Last 20: of the last 20
        executions, the share right first time (estimate &amp; check) or aligned with a single move (corrective loop).
      </p>
      <NdMappingsSection />
    </div>
  );
}
