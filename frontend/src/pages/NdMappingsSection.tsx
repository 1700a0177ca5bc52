/** The mappings of several coordinates, under the 1-D ones in the mappings list: each labelled
 *  with its shape ("2 coordinates from 2 signals"), its tuples and expected error per coordinate. */
import { allNdMappings, api, messageOf, type NdFunction, type NdMapping } from "../api/client";
import { Notice } from "../components/ui";
import { ndShape, qty, when } from "../format";
import { go, useLiveRefresh, useResource } from "../hooks";
import { expectedError } from "./NdMappingPage";

interface Row {
  m: NdMapping;
  fn: NdFunction | null;
}

async function load(signal: AbortSignal): Promise<Row[]> {
  const ms = await allNdMappings({ signal });
  return Promise.all(
    ms.map(async (m) => ({
      m,
      fn: await api("get_nd_function", { path: { mapping_id: m.id }, query: { points: 11, grid: 3 }, signal }).catch(() => null),
    })),
  );
}

export function NdMappingsSection() {
  const rows = useResource(load, []);
  useLiveRefresh(rows.reload, (ev) => ev.kind.startsWith("nd_"), 300);
  if (rows.error && !rows.data) return <Notice kind="error">{messageOf(rows.error)}</Notice>;
  if (!rows.data) return null;
  return (
    <section className="nd-list" aria-labelledby="nd-list-h" data-testid="nd-mappings">
      <h2 id="nd-list-h">Mappings of several coordinates</h2>
      {rows.data.length === 0 ? (
        <p className="muted">
          None yet. When several signals each feel several coordinates (a peg's x and y in a force sensor's Fx and Fy), one mapping learns them
          together: <a href="#/nd-mappings/new" className="in-text">create one</a>.
        </p>
      ) : (
        <div className="table-scroll" tabIndex={0} role="region" aria-label="Mappings of several coordinates">
          <table className="table mappings" data-testid="nd-mappings-table">
            <thead>
              <tr>
                <th>Mapping</th>
                <th>Cell</th>
                <th>How it learns</th>
                <th>Reference</th>
                <th className="num">Tuples</th>
                <th className="num" title="Per coordinate: the median of the expected error along the slices, in its unit">
                  Expected error
                </th>
              </tr>
            </thead>
            <tbody>
              {rows.data.map(({ m, fn }) => (
                <tr key={m.id} data-nd-mapping-row={m.name} className="clickable" onClick={() => go(`nd-mappings/${m.id}`)}>
                  <td>
                    <a href={`#/nd-mappings/${m.id}`} data-nav="" onClick={(e) => e.stopPropagation()}>
                      <b>{m.name}</b>
                    </a>{" "}
                    <span className="chip nd" data-testid="nd-shape">
                      {ndShape(m.n, m.m)}
                    </span>
                    <div className="muted small">
                      {m.coordinates.map((c) => `${c.name} ${qty(c.range_lo, c.unit)} … ${qty(c.range_hi, c.unit)}`).join(" · ")} from{" "}
                      {m.signals.map((s) => s.expression).join(", ")}
                    </div>
                  </td>
                  <td>
                    <span className="cell-name" title={m.cell}>
                      {m.cell}
                    </span>
                  </td>
                  <td>
                    <span className={`chip ${m.motion_alters_signal ? "loop" : "est"}`}>{m.motion_alters_signal ? "Corrective loop" : "Estimate"}</span>
                  </td>
                  <td>{m.reference ? <span className="muted small">{when(m.reference.recorded_at)}</span> : <span className="tag warn">not recorded</span>}</td>
                  <td className="num" data-col="tuples">
                    {m.active_tuples}
                  </td>
                  <td className="num" data-col="error">
                    {fn
                      ? m.coordinates.map((c, j) => (
                          <div key={c.name}>
                            {c.name} ±{qty(expectedError(fn, j).median, c.unit, { sign: false })}
                          </div>
                        ))
                      : "–"}
                    {fn?.fit.method === "initial" && <div className="muted small">first guess</div>}
                  </td>
                </tr>
              ))}
            </tbody>
          </table>
        </div>
      )}
    </section>
  );
}
