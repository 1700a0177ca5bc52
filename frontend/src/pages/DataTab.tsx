import { useState } from "react";
import { api, ApiError, messageOf, type Mapping, type TupleCreate } from "../api/client";
import { Explain, FileButton, Notice, WriteButton } from "../components/ui";
import { exampleSeedFile, isPlainDecimal, parseNumber, qty, sig, unitSymbol } from "../format";
import { useCan } from "../hooks";

// ------------------------------------------------------------------ CSV

export function parseCsv(text: string): string[][] {
  const rows: string[][] = [];
  let row: string[] = [];
  let cell = "";
  let quoted = false;
  const delim = (text.split("\n")[0].match(/;/g)?.length ?? 0) > (text.split("\n")[0].match(/,/g)?.length ?? 0) ? ";" : ",";
  for (let i = 0; i < text.length; i++) {
    const c = text[i];
    if (quoted) {
      if (c === '"' && text[i + 1] === '"') {
        cell += '"';
        i++;
      } else if (c === '"') quoted = false;
      else cell += c;
    } else if (c === '"') quoted = true;
    else if (c === delim) {
      row.push(cell);
      cell = "";
    } else if (c === "\n" || c === "\r") {
      if (c === "\r" && text[i + 1] === "\n") i++;
      row.push(cell);
      rows.push(row);
      row = [];
      cell = "";
    } else cell += c;
  }
  if (cell !== "" || row.length) {
    row.push(cell);
    rows.push(row);
  }
  return rows.filter((r) => r.some((c) => c.trim() !== ""));
}

/** A text that a spreadsheet would run as a formula (OWASP's list: it starts with = + - @, a
 * tab or a carriage return), unless it is exactly a plain number such as "-3.5". */
function formulaLike(s: string): boolean {
  return /^[=+\-@\t\r]/.test(s) && !isPlainDecimal(s);
}

function csvCell(v: unknown): string {
  if (v === null || v === undefined) return "";
  let s = typeof v === "object" ? JSON.stringify(v) : String(v);
  // A note like =HYPERLINK(…) or @SUM(…) is written as text: a leading ' makes a spreadsheet show
  // it instead of running it (numbers, which are not text, stay numbers).
  if (typeof v !== "number" && formulaLike(s)) s = `'${s}`;
  return /[",\n\r\t]/.test(s) ? `"${s.replace(/"/g, '""')}"` : s;
}

export function toCsv(header: string[], rows: unknown[][]): string {
  return [header, ...rows].map((r) => r.map(csvCell).join(",")).join("\r\n") + "\r\n";
}

function download(name: string, type: string, text: string) {
  const blob = new Blob([text], { type });
  const a = document.createElement("a");
  a.href = URL.createObjectURL(blob);
  a.download = name;
  document.body.appendChild(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(a.href), 10000);
}

const slug = (s: string) => s.toLowerCase().replace(/[^a-z0-9]+/g, "-").replace(/^-|-$/g, "") || "mapping";

// ------------------------------------------------------------------ export

async function exportTuples(m: Mapping, format: "csv" | "json") {
  const tuples = await api("list_tuples", { path: { mapping_id: m.id }, query: { limit: 100000 } });
  const name = `changecal-${slug(m.name)}-tuples.${format}`;
  if (format === "json") return download(name, "application/json", JSON.stringify({ mapping: m, tuples }, null, 2));
  const header = ["id", "x", "s", "x_uncertainty", "unit", "signal_unit", "source", "active", "attempt_id", "attempt_number", "loop_id", "loop_number", "reference_id", "created_at", "actor", "note", "discard_reason"];
  download(
    name,
    "text/csv",
    toCsv(
      header,
      tuples.map((t) => [t.id, t.x, t.s, t.x_uncertainty, m.unit, m.signal_unit, t.source, t.active, t.attempt_id, t.attempt_number, t.loop_id, t.loop_number, t.reference_id, t.created_at, t.actor, t.note, t.discard_reason]),
    ),
  );
}

/** Every page of a list the service hands out 1000 at a time (newest first), oldest first. */
async function allPages<T>(page: (offset: number) => Promise<T[]>): Promise<T[]> {
  const out: T[] = [];
  for (let offset = 0; ; offset += 1000) {
    const rows = await page(offset);
    out.push(...rows);
    if (rows.length < 1000) return out.reverse();
  }
}

async function allEvents(mappingId: number) {
  const out: Awaited<ReturnType<typeof api<"list_mapping_events">>> = [];
  for (let after = 0; ; ) {
    const rows = await api("list_mapping_events", { path: { mapping_id: mappingId }, query: { after, limit: 10000 } });
    out.push(...rows);
    if (rows.length < 10000) return out;
    after = rows[rows.length - 1].id;
  }
}

async function exportHistory(m: Mapping, format: "csv" | "json") {
  const path = { mapping_id: m.id };
  const [stats, attempts, loops, events] = await Promise.all([
    api("get_stats", { path }),
    m.motion_alters_signal ? Promise.resolve([]) : allPages((offset) => api("list_attempts", { path, query: { limit: 1000, offset } })),
    m.motion_alters_signal ? allPages((offset) => api("list_loops", { path, query: { limit: 1000, offset } })) : Promise.resolve([]),
    allEvents(m.id),
  ]);
  const name = `changecal-${slug(m.name)}-history.${format}`;
  if (format === "json") return download(name, "application/json", JSON.stringify({ mapping: m, stats, attempts, loops, events }, null, 2));
  const success = new Map(stats.outcomes.map((o) => [`${o.kind}${o.id}`, o]));
  const header = [
    "kind", "id", "started", "finished", "outcome", "success", "execution", "running_rate", "last20_rate",
    "signal_change", "estimate", "found_x", "guidance", "moves", "correction", "tuples_learned", "unit", "reason",
  ];
  const rows: unknown[][] = [];
  for (const a of attempts) {
    const o = success.get(`attempt${a.id}`);
    rows.push(["attempt", a.id, a.created_at, a.finished_at, a.state, o ? o.success : "", o?.n ?? "", o?.overall_rate ?? "", o?.last20_rate ?? "",
      a.s_act, a.x_est, a.found_x, a.guidance, "", "", a.tuple_id ? 1 : 0, m.unit, a.reason]);
  }
  for (const l of loops) {
    const o = success.get(`loop${l.id}`);
    rows.push(["loop", l.id, l.created_at, l.finished_at, l.status, o ? o.success : "", o?.n ?? "", o?.overall_rate ?? "", o?.last20_rate ?? "",
      l.steps[0]?.reading ?? "", "", "", "", l.moves, l.correction, l.tuples_learned, m.unit, l.message ?? l.reason]);
  }
  rows.sort((p, q) => String(p[2]).localeCompare(String(q[2])));
  download(name, "text/csv", toCsv(header, rows));
}

// ------------------------------------------------------------------ import

interface Row {
  line: number;
  cells: Record<string, string>;
  body: Record<string, unknown>;
  /** Problems found before asking the service (a cell that is not a number). */
  local: string[];
}

function numberCell(text: string, what: string, local: string[]): number | undefined {
  const v = parseNumber(text ?? "");
  if (v === undefined) return undefined;
  if (typeof v === "number") return v;
  local.push(`${what}: “${v}” is not a number (write a plain decimal number, e.g. -3.5 or 1.2e3)`);
  return undefined;
}

function rowsFromCsv(text: string, m: Mapping): { rows: Row[]; columns: string[]; problem: string | null } {
  const table = parseCsv(text);
  if (!table.length) return { rows: [], columns: [], problem: null };
  const first = table[0].map((c) => c.trim().toLowerCase());
  const hasHeader = first.some((c) => c !== "" && typeof parseNumber(c) !== "number");
  const columns = hasHeader ? table[0].map((c) => c.trim()) : ["x", "s", "note"].slice(0, Math.max(2, table[0].length));
  const norm = columns.map((c) => c.toLowerCase().replace(/\s*\(.*\)$/, ""));
  const xi = norm.findIndex((c) => c === "x" || c === "displacement" || c === "x_mm" || c === "x_deg");
  const si = norm.findIndex((c) => c === "s" || c === "signal" || c === "signal_change");
  const ni = norm.findIndex((c) => c === "note" || c === "comment");
  const ui = norm.findIndex((c) => c === "x_uncertainty" || c === "uncertainty");
  const ch = m.channels.map((c) => [c, columns.findIndex((x) => x === c)] as const).filter(([, i]) => i >= 0);
  let problem: string | null = null;
  if (xi < 0) problem = `The header has no column “x” (the displacement in ${unitSymbol(m.unit)}). Columns found: ${columns.join(", ")}.`;
  else if (si < 0 && !ch.length) problem = `The header needs a column “s” (signal change from the reference) or the raw readings (${m.channels.join(", ")}).`;
  const rows = table.slice(hasHeader ? 1 : 0).map((cells, k) => {
    const body: Record<string, unknown> = {};
    const local: string[] = [];
    const xv = numberCell(cells[xi] ?? "", "x", local);
    if (xv !== undefined) body.x = xv;
    else if (!local.length) local.push("x: missing");
    if (si >= 0 && (cells[si] ?? "").trim() !== "") {
      const sv = numberCell(cells[si], "s", local);
      if (sv !== undefined) body.s = sv;
    } else if (ch.length) body.readings = Object.fromEntries(ch.map(([c, i]) => [c, numberCell(cells[i] ?? "", c, local) ?? null]));
    if (ni >= 0 && cells[ni]) body.note = cells[ni].trim();
    if (ui >= 0 && (cells[ui] ?? "").trim() !== "") {
      const uv = numberCell(cells[ui], "x_uncertainty", local);
      if (uv !== undefined) body.x_uncertainty = uv;
    }
    return {
      line: k + (hasHeader ? 2 : 1),
      cells: Object.fromEntries(columns.map((c, i) => [c, cells[i] ?? ""])),
      body,
      local,
    };
  });
  return { rows, columns, problem };
}

export function DataTab({ mapping }: { mapping: Mapping }) {
  const [text, setText] = useState("");
  const [fileName, setFileName] = useState<string | null>(null);
  const [preview, setPreview] = useState<{ rows: Row[]; columns: string[]; errors: Record<number, string[]>; values: { x: number; s: number; already_stored?: boolean }[] | null; problem: string | null } | null>(null);
  const [busy, setBusy] = useState(false);
  const [result, setResult] = useState<string | null>(null);
  const [failure, setFailure] = useState<string | null>(null);
  const [exportError, setExportError] = useState<string | null>(null);
  const unit = mapping.unit;
  const can = useCan("operator");

  async function check(csv = text) {
    setResult(null);
    setFailure(null);
    const parsed = rowsFromCsv(csv, mapping);
    if (parsed.problem || !parsed.rows.length) {
      setPreview({ ...parsed, errors: {}, values: null, problem: parsed.problem ?? "The file has no rows." });
      return;
    }
    // Rows with a cell that is not a number are reported here; the service checks all the others
    // (range, readings, reference) and reports every row it refuses as tuples.<i>.<field>.
    const errors: Record<number, string[]> = {};
    parsed.rows.forEach((r, i) => {
      if (r.local.length) errors[i] = [...r.local];
    });
    const sent = parsed.rows.map((r, i) => [r, i] as const).filter(([r]) => !r.local.length);
    let values: { x: number; s: number; already_stored?: boolean }[] | null = null;
    let problem: string | null = null;
    if (sent.length) {
      setBusy(true);
      try {
        const r = await api("import_tuples", {
          path: { mapping_id: mapping.id },
          body: { tuples: sent.map(([x]) => x.body as TupleCreate), dry_run: true },
        });
        if (!Object.keys(errors).length) values = r.preview;
        else {
          // show what the good rows would become, even though nothing can be imported yet
          values = [];
          r.preview.forEach((v, k) => (values![sent[k][1]] = v));
        }
      } catch (err) {
        if (err instanceof ApiError) {
          const other: string[] = [];
          for (const e of err.errors) {
            const m = /^tuples\.(\d+)(?:\.(.+))?$/.exec(e.field);
            if (m && sent[Number(m[1])]) (errors[sent[Number(m[1])][1]] ??= []).push(`${m[2] ?? "row"}: ${e.message}`);
            else other.push(`${e.field}: ${e.message}`);
          }
          problem = other.length ? other.join("; ") : err.errors.length ? null : err.detail;
        } else setFailure(messageOf(err));
      } finally {
        setBusy(false);
      }
    }
    setPreview({ ...parsed, errors, values, problem });
  }

  async function doImport() {
    if (!preview?.values || Object.keys(preview.errors).length) return;
    setBusy(true);
    setFailure(null);
    try {
      const r = await api("import_tuples", {
        path: { mapping_id: mapping.id },
        body: { tuples: preview.rows.map((x) => x.body as TupleCreate), dry_run: false },
      });
      setResult(`Imported ${r.imported} seed point${r.imported === 1 ? "" : "s"}. The change function now uses them (see the Change function tab).`);
      setPreview(null);
      setText("");
      setFileName(null);
    } catch (err) {
      setFailure(messageOf(err));
    } finally {
      setBusy(false);
    }
  }

  const nErr = preview ? Object.keys(preview.errors).length : 0;
  return (
    <div className="data-tab" data-testid="data-tab">
      <section className="card">
        <h2>Export</h2>
        <p className="muted">
          Everything ChangeCal has learned for {mapping.name}, or everything that happened, as a spreadsheet (CSV) or as data (JSON). Displacements
          are in {unitSymbol(unit)}, signals in {mapping.signal_unit} relative to the reference (the columns <code>unit</code> and{" "}
          <code>signal_unit</code> say so in the file).
        </p>
        <div className="row wrap">
          <button className="btn" data-nav="" data-testid="export-tuples-csv" onClick={() => exportTuples(mapping, "csv").catch((e) => setExportError(messageOf(e)))}>
            Learned points (CSV)
          </button>
          <button className="btn" data-nav="" data-testid="export-tuples-json" onClick={() => exportTuples(mapping, "json").catch((e) => setExportError(messageOf(e)))}>
            Learned points (JSON)
          </button>
          <button className="btn" data-nav="" data-testid="export-history-csv" onClick={() => exportHistory(mapping, "csv").catch((e) => setExportError(messageOf(e)))}>
            History (CSV)
          </button>
          <button className="btn" data-nav="" data-testid="export-history-json" onClick={() => exportHistory(mapping, "json").catch((e) => setExportError(messageOf(e)))}>
            History (JSON)
          </button>
        </div>
        {exportError && <Notice kind="error">{exportError}</Notice>}
      </section>

      <section className="card">
        <h2>Import seed points</h2>
        <p>
          Known points of the sensor's curve give ChangeCal a head start, e.g. read off the sensor's datasheet or measured once by hand. One row per
          point: the displacement <code>x</code> in {unitSymbol(unit)} from the reference and either the signal change <code>s</code> (in{" "}
          {mapping.signal_unit}, relative to the reference) or the raw readings ({mapping.channels.map((c) => <code key={c}>{c}</code>)}) — raw readings need the
          reference to be recorded. An optional <code>note</code> column is kept with each point.
        </p>
        <Explain summary="Example file">
          <pre data-testid="example-seed-file">{exampleSeedFile(mapping)}</pre>
        </Explain>
        <div className="row wrap">
          <FileButton
            accept=".csv,text/csv,text/plain"
            testid="import-file"
            onFile={(name, text) => {
              setText(text);
              setFileName(name);
              void check(text);
            }}
          >
            Choose a CSV file…
          </FileButton>
          <span className="muted">{fileName ? `File: ${fileName}` : "or paste the rows here:"}</span>
        </div>
        <textarea
          rows={5}
          className="mono"
          data-testid="import-text"
          data-write=""
          disabled={!can}
          placeholder={exampleSeedFile(mapping).split("\n").slice(0, 2).join("\n")}
          value={text}
          onChange={(e) => {
            setText(e.target.value);
            setPreview(null);
          }}
        />
        <div className="row">
          <WriteButton disabled={!text.trim()} busy={busy} onClick={() => check()} data-testid="import-check">
            Check the rows
          </WriteButton>
          <span className="muted">Nothing is stored until you press Import.</span>
        </div>

        {preview && (
          <div className="preview" data-testid="import-preview">
            {preview.problem && <Notice kind="error">{preview.problem}</Notice>}
            {nErr > 0 && (
              <Notice kind="error" title={`${nErr} of ${preview.rows.length} rows need a change`}>
                Nothing can be imported until every row is right: ChangeCal imports all rows or none.
              </Notice>
            )}
            {preview.values && nErr === 0 && (() => {
              const stored = preview.values.filter((v) => v?.already_stored).length;
              return stored === 0 ? (
                <Notice kind="ok" title={`All ${preview.rows.length} rows are fine`}>
                  This is what will be stored.
                </Notice>
              ) : (
                <Notice kind="warn" title={`All ${preview.rows.length} rows are fine, and ${stored === preview.rows.length ? "all of them are" : `${stored} of them ${stored === 1 ? "is" : "are"}`} stored already`}>
                  <span data-testid="import-already-stored">
                    {stored === 1 ? "One row has" : `${stored} rows have`} the x and s of a learned point this mapping holds (marked “stored already”): importing
                    again would count each twice. Remove those rows, or import anyway if they are new measurements that happen to agree.
                  </span>
                </Notice>
              );
            })()}
            {preview.rows.length > 0 && (
              <div className="table-scroll" tabIndex={0} role="region" aria-label="Rows of the import">
                <table className="table compact">
                  <thead>
                    <tr>
                      <th>Line</th>
                      {preview.columns.map((c) => (
                        <th key={c}>{c}</th>
                      ))}
                      {preview.values && nErr === 0 && (
                        <>
                          <th className="num">Stored: x ({unitSymbol(unit)})</th>
                          <th className="num">Stored: s ({mapping.signal_unit})</th>
                        </>
                      )}
                      <th>Check</th>
                    </tr>
                  </thead>
                  <tbody>
                    {preview.rows.slice(0, 500).map((r, i) => {
                      const errs = preview.errors[i];
                      const v = preview.values?.[i];
                      return (
                        <tr key={i} className={errs ? "row-error" : ""} data-import-row={i}>
                          <td>{r.line}</td>
                          {preview.columns.map((c) => (
                            <td key={c}>{r.cells[c]}</td>
                          ))}
                          {preview.values && nErr === 0 && (
                            <>
                              <td className="num">{v ? qty(v.x, unit) : ""}</td>
                              <td className="num">{v ? sig(v.s) : ""}</td>
                            </>
                          )}
                          <td>
                            {errs ? (
                              <span className="field-error">{errs.join("; ")}</span>
                            ) : preview.problem ? (
                              ""
                            ) : v?.already_stored ? (
                              <span className="warn-text">✓ fine · stored already</span>
                            ) : (
                              <span className="ok-text">✓ fine</span>
                            )}
                          </td>
                        </tr>
                      );
                    })}
                  </tbody>
                </table>
              </div>
            )}
            <div className="actions">
              <WriteButton className="btn primary" disabled={!preview.values || nErr > 0} busy={busy} onClick={doImport} data-testid="import-go">
                Import {preview.values && nErr === 0 ? `${preview.rows.length} point${preview.rows.length === 1 ? "" : "s"}` : ""}
              </WriteButton>
            </div>
          </div>
        )}
        {result && (
          <Notice kind="ok">
            <span data-testid="import-result">{result}</span>
          </Notice>
        )}
        {failure && <Notice kind="error">{failure}</Notice>}
      </section>
    </div>
  );
}
