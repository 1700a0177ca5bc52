import { useState } from "react";
import { allPages, api, ApiError, messageOf, type LatestReadings, type Mapping } from "../api/client";
import { ago, coordinateLabel, num, parseNumber, qty, unitSymbol, when } from "../format";
import { useCan, useNow, useResource } from "../hooks";
import { Field, Notice, WriteButton } from "../components/ui";

/** The guided "record the reference" step: the robot at p_ref, the part where it belongs. */
export function ReferenceStep({ mapping, onRecorded }: { mapping: Mapping; onRecorded: (m: Mapping) => void }) {
  const can = useCan("operator");
  const now = useNow(2000);
  const unit = unitSymbol(mapping.unit);
  const [latest, setLatest] = useState<LatestReadings | null>(null);
  const [latestError, setLatestError] = useState<string | null>(null);
  const [readings, setReadings] = useState<Record<string, string>>(() =>
    Object.fromEntries(mapping.channels.map((c) => [c, ""])),
  );
  const [position, setPosition] = useState<string>(mapping.reference ? String(mapping.reference.position) : "");
  const [note, setNote] = useState("");
  const [errors, setErrors] = useState<Record<string, string>>({});
  const [summary, setSummary] = useState<string | null>(null);
  const [done, setDone] = useState<string | null>(null);
  const [busy, setBusy] = useState(false);

  async function take() {
    setLatestError(null);
    setDone(null);
    try {
      const r = await api("get_latest_readings", { path: { mapping_id: mapping.id } });
      setLatest(r);
      setReadings(Object.fromEntries(mapping.channels.map((c) => [c, r.readings[c] !== undefined ? String(r.readings[c]) : ""])));
    } catch (err) {
      setLatest(null);
      setLatestError(messageOf(err));
    }
  }

  async function record() {
    setBusy(true);
    setErrors({});
    setSummary(null);
    setDone(null);
    const body: Record<string, unknown> = {
      readings: Object.fromEntries(Object.entries(readings).map(([k, v]) => [k, parseNumber(v)]).filter(([, v]) => v !== undefined)),
      note,
    };
    const p = parseNumber(position);
    if (p !== undefined) body.position = p;
    try {
      const m = await api("record_reference", { path: { mapping_id: mapping.id }, body });
      setDone(
        `Recorded: p_ref = ${qty(m.reference?.position, m.unit, { sign: false })}, reference signal ${num(m.reference?.s_ref)}. From now on every reading is compared with it.`,
      );
      onRecorded(m);
    } catch (err) {
      if (err instanceof ApiError) {
        setErrors(err.byField());
        setSummary(err.errors.length ? "Not recorded: see the message by the field." : err.detail);
      } else setSummary(messageOf(err));
    } finally {
      setBusy(false);
    }
  }

  const ref = mapping.reference;
  return (
    <div className="reference-step" data-testid="reference-step">
      <ol className="steps">
        <li>
          <b>Put the part where it belongs</b> — the position your robot program was taught for (the rod exactly at the light barrier, not
          turned). This is “no change”: every later reading is compared with this one.
        </li>
        <li>
          <b>Move the robot to its reference position</b> for this part and let the controller send one reading to ChangeCal (run one
          estimate, or start the cell). Then take those readings here:
          <div className="row">
            <WriteButton type="button" onClick={take} data-testid="take-readings">
              Take the controller's latest readings
            </WriteButton>
            {latest && (
              <span className="muted" data-testid="latest-info">
                Sent {ago(latest.at, now)} ({when(latest.at)}) with {latest.source.replace(/_/g, " ")}.
              </span>
            )}
          </div>
          {latestError && (
            <Notice kind="warn" title="No readings from the controller yet">
              {latestError}. You can also type the readings below, as the controller shows them.
            </Notice>
          )}
          <div className="readings-grid">
            {mapping.channels.map((c) => (
              <Field key={c} label={<code>{c}</code>} error={errors[`readings.${c}`]} testid={`readings.${c}`}>
                {(id, d) => (
                  <input
                    id={id}
                    name={`readings.${c}`}
                    aria-describedby={d || undefined}
                    inputMode="decimal"
                    value={readings[c] ?? ""}
                    disabled={!can}
                    data-write=""
                    onChange={(e) => setReadings({ ...readings, [c]: e.target.value })}
                  />
                )}
              </Field>
            ))}
          </div>
          {errors.readings && <div className="field-error">{errors.readings}</div>}
        </li>
        <li>
          <b>Confirm where the robot stands:</b> its {coordinateLabel(mapping.coordinate).toLowerCase()} in the {mapping.task_frame} frame, as the
          controller shows it (p_ref, in {unit}). Every correction is relative to it.
          <div className="grid2">
            <Field label={`Reference position p_ref (${unit})`} error={errors.position} testid="position">
              {(id, d) => (
                <input
                  id={id}
                  name="position"
                  aria-describedby={d || undefined}
                  inputMode="decimal"
                  value={position}
                  disabled={!can}
                  data-write=""
                  onChange={(e) => setPosition(e.target.value)}
                />
              )}
            </Field>
            <Field label="Note (optional)" error={errors.note} testid="note">
              {(id) => (
                <input id={id} value={note} disabled={!can} data-write="" placeholder="e.g. after re-teaching the fixture" onChange={(e) => setNote(e.target.value)} />
              )}
            </Field>
          </div>
        </li>
      </ol>
      {summary && <Notice kind="error">{summary}</Notice>}
      {done && (
        <Notice kind="ok" title="Reference recorded">
          <span data-testid="reference-done">{done}</span>
        </Notice>
      )}
      <div className="actions">
        <WriteButton onClick={record} busy={busy} className="btn primary" data-testid="record-reference">
          {ref ? "Record the new reference" : "Record the reference"}
        </WriteButton>
        {ref && <span className="muted">The tuples learned so far stay; they were measured against the old reference.</span>}
      </div>
    </div>
  );
}

export function ReferenceHistory({ mapping }: { mapping: Mapping }) {
  const refs = useResource(
    (signal) => allPages((query) => api("list_references", { path: { mapping_id: mapping.id }, query, signal })),
    [mapping.id, mapping.revision],
  );
  if (!refs.data?.length) return <p className="muted">No reference recorded yet.</p>;
  return (
    <table className="table">
      <thead>
        <tr>
          <th>Recorded</th>
          <th>p_ref</th>
          <th>Readings</th>
          <th>Reference signal</th>
          <th>By</th>
          <th>Note</th>
        </tr>
      </thead>
      <tbody>
        {[...refs.data].reverse().map((r) => (
          <tr key={r.id} className={r.id === mapping.reference?.id ? "current" : ""}>
            <td>
              {when(r.recorded_at)} {r.id === mapping.reference?.id && <span className="tag">in use</span>}
            </td>
            <td>{qty(r.position, mapping.unit, { sign: false })}</td>
            <td>
              {Object.entries(r.readings)
                .map(([k, v]) => `${k} = ${num(v)}`)
                .join(", ")}
            </td>
            <td>{num(r.s_ref)}</td>
            <td>{r.actor}</td>
            <td>{r.note}</td>
          </tr>
        ))}
      </tbody>
    </table>
  );
}
