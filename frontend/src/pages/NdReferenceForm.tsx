/** Record the reference of a mapping of several coordinates: the pose (one number per
 *  coordinate) and the raw readings there per channel (each signal's s_ref follows from its
 *  expression) or the signal vector itself. The service's refusals are shown by their field. */
import { useState, type FormEvent } from "react";
import { api, ApiError, messageOf, type NdMapping } from "../api/client";
import { Field, Notice, WriteButton } from "../components/ui";
import { ProblemText, serverProblems, type Problems } from "../forms";
import { parseNumber, unitSymbol } from "../format";
import { useCan } from "../hooks";

const typed = (text: string) => parseNumber(text) ?? null;

export function NdReferenceForm({ m, onRecorded }: { m: NdMapping; onRecorded: () => void }) {
  const can = useCan();
  const [pose, setPose] = useState<string[]>(m.coordinates.map((_, i) => String(m.reference?.pose[i] ?? 0)));
  const [mode, setMode] = useState<"readings" | "s_ref">("readings");
  const [readings, setReadings] = useState<Record<string, string>>(Object.fromEntries(m.channels.map((c) => [c, ""])));
  const [sRef, setSRef] = useState<string[]>(m.signals.map(() => "0"));
  const [problems, setProblems] = useState<Problems>({});
  const [summary, setSummary] = useState<string | null>(null);
  const [busy, setBusy] = useState(false);

  async function submit(e: FormEvent) {
    e.preventDefault();
    setProblems({});
    setSummary(null);
    setBusy(true);
    const body: Record<string, unknown> = { pose: pose.map(typed) };
    if (mode === "readings") body.readings = Object.fromEntries(Object.entries(readings).map(([k, v]) => [k, typed(v)]));
    else body.s_ref = sRef.map(typed);
    try {
      await api("record_nd_reference", { path: { mapping_id: m.id }, body });
      onRecorded();
    } catch (err) {
      if (err instanceof ApiError && err.errors.length) {
        const named = serverProblems(err, { pose: "the pose", readings: "the readings", s_ref: "the signals" }, {}, {});
        // the route names its own body's fields (readings.fy); a mapping's body prefixes reference.
        const by = Object.fromEntries(Object.entries(named).map(([k, p]) => [k.replace(/^reference\./, ""), p]));
        setProblems(by);
        setSummary(`Not recorded: ${Object.values(by).map((p) => p.message).join("; ")}`);
      } else setSummary(`Not recorded: ${messageOf(err)}`);
    } finally {
      setBusy(false);
    }
  }
  const err = (k: string) => (problems[k] ? <ProblemText p={problems[k]} /> : undefined);
  const numberInput = (k: string, value: string, set: (v: string) => void) => (id: string, d: string) => (
    <input
      id={id}
      name={k}
      value={value}
      inputMode="decimal"
      autoComplete="off"
      aria-describedby={d || undefined}
      aria-invalid={problems[k] ? true : undefined}
      disabled={!can}
      data-write=""
      onChange={(e) => set(e.target.value)}
    />
  );
  return (
    <form className="editor nd-reference-form" onSubmit={submit} noValidate data-testid="nd-reference-form">
      <p className="muted small">
        Put the part at the reference (where no correction is needed) and give the pose and the readings there; every tuple, estimate and loop is
        counted from it. Recording it again ends the mapping's running loops.
      </p>
      <div className="grid-auto">
        {m.coordinates.map((c, i) => (
          <Field key={c.name} label={`p_ref ${c.name} (${unitSymbol(c.unit)})`} error={err(`pose.${i}`)} testid={`pose.${i}`}>
            {numberInput(`pose.${i}`, pose[i], (v) => setPose(pose.map((p, j) => (j === i ? v : p))))}
          </Field>
        ))}
      </div>
      <div className="field" role="radiogroup" aria-label="What you give at the reference">
        <label className="check">
          <input type="radio" name="ref-mode" checked={mode === "readings"} disabled={!can} onChange={() => setMode("readings")} /> The raw readings per
          channel
        </label>{" "}
        <label className="check">
          <input type="radio" name="ref-mode" checked={mode === "s_ref"} disabled={!can} onChange={() => setMode("s_ref")} /> The signals themselves
        </label>
      </div>
      <div className="grid-auto">
        {mode === "readings"
          ? m.channels.map((ch) => (
              <Field key={ch} label={`Reading of ${ch}`} error={err(`readings.${ch}`)} testid={`readings.${ch}`}>
                {numberInput(`readings.${ch}`, readings[ch] ?? "", (v) => setReadings({ ...readings, [ch]: v }))}
              </Field>
            ))
          : m.signals.map((s, i) => (
              <Field key={s.name} label={`${s.name}${s.unit ? ` (${s.unit})` : ""}`} error={err(`s_ref.${i}`)} testid={`s_ref.${i}`}>
                {numberInput(`s_ref.${i}`, sRef[i], (v) => setSRef(sRef.map((p, j) => (j === i ? v : p))))}
              </Field>
            ))}
      </div>
      {summary && (
        <Notice kind="error">
          <span data-testid="nd-reference-summary">{summary}</span>
        </Notice>
      )}
      <div className="actions">
        <WriteButton type="submit" className="btn primary" busy={busy} data-testid="record-nd-reference">
          Record the reference
        </WriteButton>
      </div>
    </form>
  );
}
