/**
 * A new mapping of several coordinates (issue 15): n coordinates (name, unit, range, tolerance)
 * from m >= n signals (expression, unit, noise band), optionally the first guess of how each
 * signal moves per coordinate (the initial Jacobian). The service's 422 is shown by the field it
 * names (`coordinates.1.range_hi`, `signals.0.noise_band`, `initial_jacobian`), as the 1-D form.
 */
import { useEffect, useRef, useState, type FormEvent } from "react";
import { api, ApiError, messageOf } from "../api/client";
import { Field, Notice, WriteButton } from "../components/ui";
import { checkExpression } from "../expression";
import { expressionProblem, isProblem, nameRule, numberRule, ProblemText, serverProblems, type Problem, type Problems } from "../forms";
import { parseNumber } from "../format";
import { go, useCan } from "../hooks";

interface CoordinateRow {
  name: string;
  unit: string;
  range_lo: string;
  range_hi: string;
  tolerance: string;
}

interface SignalRow {
  name: string;
  expression: string;
  unit: string;
  noise_band: string;
}

interface Form {
  name: string;
  description: string;
  task_frame: string;
  cell: string;
  coordinates: CoordinateRow[];
  signals: SignalRow[];
  motion_alters_signal: boolean;
  max_loop_steps: string;
  jacobian_given: boolean;
  /** rows (signals) of columns (coordinates), as typed */
  jacobian: string[][];
}

const MAX_COORDINATES = 6;
const MAX_SIGNALS = 16;

const coordinate = (name: string): CoordinateRow => ({ name, unit: "mm", range_lo: "-5", range_hi: "5", tolerance: "" });
const signal = (expression: string): SignalRow => ({ name: "", expression, unit: "counts", noise_band: "" });

const EMPTY: Form = {
  name: "",
  description: "",
  task_frame: "world",
  cell: "default",
  coordinates: [coordinate("x"), coordinate("y")],
  signals: [signal(""), signal("")],
  motion_alters_signal: true,
  max_loop_steps: "20",
  jacobian_given: false,
  jacobian: [],
};

/** The peg-in-hole example (sim/peghole.py): a wrist force/torque sensor's Fx and Fy both feel x and y. */
const PEG: Form = {
  ...EMPTY,
  name: "Peg",
  task_frame: "fixture",
  description: "the hole's offset from the peg, felt by the wrist force sensor",
  coordinates: [
    { name: "x", unit: "mm", range_lo: "-5", range_hi: "5", tolerance: "0.5" },
    { name: "y", unit: "mm", range_lo: "-5", range_hi: "5", tolerance: "0.5" },
  ],
  signals: [
    { name: "Fx", expression: "fx", unit: "N", noise_band: "0.12" },
    { name: "Fy", expression: "fy", unit: "N", noise_band: "0.12" },
  ],
};

/** The field names of the service's answers, in the form's words. */
const LABELS: Record<string, string> = {
  name: "Name",
  task_frame: "Task frame",
  cell: "Cell",
  description: "Description",
  max_loop_steps: "Most moves of one corrective loop",
  range_lo: "the range's lower end",
  range_hi: "the range's upper end",
  noise_band: "the noise band",
  initial_jacobian: "the first guess",
  s_ref: "the reference's signals",
};

/** A number as typed: the number, or the text as it is (the service names what is wrong with it). */
function numberOrText(text: string): number | string | undefined {
  const v = parseNumber(text);
  return v === undefined ? undefined : v;
}

/** The first guess's entry (signal i, coordinate j) as typed; untouched, the default's (1 on the diagonal). */
const jacAt = (f: Form, i: number, j: number): string => f.jacobian[i]?.[j] ?? (i === j ? "1" : "0");

function toBody(f: Form): Record<string, unknown> {
  const body: Record<string, unknown> = {
    name: f.name,
    description: f.description,
    task_frame: f.task_frame,
    cell: f.cell,
    motion_alters_signal: f.motion_alters_signal,
    max_loop_steps: numberOrText(f.max_loop_steps) ?? f.max_loop_steps,
    coordinates: f.coordinates.map((c) => {
      const out: Record<string, unknown> = { name: c.name, unit: c.unit, range_lo: numberOrText(c.range_lo) ?? null, range_hi: numberOrText(c.range_hi) ?? null };
      const tol = numberOrText(c.tolerance);
      if (tol !== undefined) out.tolerance = tol;
      return out;
    }),
    signals: f.signals.map((s) => {
      const out: Record<string, unknown> = { expression: s.expression, unit: s.unit || "counts", noise_band: numberOrText(s.noise_band) ?? null };
      if (s.name.trim()) out.name = s.name.trim();
      return out;
    }),
  };
  if (f.jacobian_given)
    body.initial_jacobian = f.signals.map((_, i) => f.coordinates.map((__, j) => numberOrText(jacAt(f, i, j)) ?? null));
  return body;
}

/** The form's own checks, keyed like the service's fields. */
function check(f: Form): Problems {
  const out: Problems = {};
  const put = (k: string, p: Problem | number | undefined) => {
    if (isProblem(p)) out[k] = p;
  };
  put("name", nameRule(f.name, { label: "name", required: "Give the mapping a name, e.g. “Peg”", max: 120 }));
  put("max_loop_steps", numberRule(f.max_loop_steps, { label: "the most moves", required: "Give the most moves of one loop, e.g. 20", ge: 1, integer: true }));
  f.coordinates.forEach((c, i) => {
    const n = i + 1;
    if (!c.name.trim()) out[`coordinates.${i}.name`] = { message: `Give coordinate ${n} a short name, e.g. x` };
    put(`coordinates.${i}.range_lo`, numberRule(c.range_lo, { label: "the range's lower end", required: `Give coordinate ${n}'s lower end, e.g. −5` }));
    put(`coordinates.${i}.range_hi`, numberRule(c.range_hi, { label: "the range's upper end", required: `Give coordinate ${n}'s upper end, e.g. 5` }));
    put(`coordinates.${i}.tolerance`, numberRule(c.tolerance, { label: "the tolerance" }));
  });
  f.signals.forEach((s, i) => {
    const n = i + 1;
    if (!s.expression.trim()) out[`signals.${i}.expression`] = { message: `Give signal ${n}'s channels, e.g. fx or sensor1 - sensor2` };
    else {
      const p = checkExpression(s.expression);
      if ("problem" in p) out[`signals.${i}.expression`] = expressionProblem(p, s.expression);
    }
    put(`signals.${i}.noise_band`, numberRule(s.noise_band, { label: "the noise band", required: `Give signal ${n}'s noise band: the smallest change that counts`, gt: 0 }));
  });
  if (f.jacobian_given)
    f.signals.forEach((_, i) =>
      f.coordinates.forEach((__, j) =>
        put(`initial_jacobian.${i}.${j}`, numberRule(jacAt(f, i, j), { label: "this entry", required: "Give a number (0 when this signal does not see this coordinate)" })),
      ),
    );
  return out;
}

/** The field a problem of the service is shown by: itself when the form has it, else the nearest
 *  one it has (`coordinates.0` → the coordinates' list). */
function placeOf(field: string, shown: Set<string>): string | null {
  const parts = field.split(".");
  for (let k = parts.length; k > 0; k--) {
    const f = parts.slice(0, k).join(".");
    if (shown.has(f)) return f;
  }
  return null;
}

export function NdMappingEditor() {
  const can = useCan();
  const [f, setF] = useState<Form>(EMPTY);
  const [submitted, setSubmitted] = useState(false);
  const [server, setServer] = useState<Problems>({});
  const [summary, setSummary] = useState<string | null>(null);
  const [busy, setBusy] = useState(false);
  const [focusTick, setFocusTick] = useState(0);
  const formRef = useRef<HTMLFormElement>(null);
  const own = check(f);
  const errors: Problems = { ...(submitted ? own : {}), ...server };
  const n = f.coordinates.length;
  const m = f.signals.length;

  useEffect(() => {
    if (!focusTick) return;
    const first = formRef.current?.querySelector<HTMLElement>('[aria-invalid="true"]');
    first?.focus();
    first?.scrollIntoView({ block: "center" });
  }, [focusTick]);

  const change = (next: Form) => {
    setF(next);
    setServer({});
  };
  const setCoord = (i: number, k: keyof CoordinateRow, v: string) => change({ ...f, coordinates: f.coordinates.map((c, j) => (j === i ? { ...c, [k]: v } : c)) });
  const setSignal = (i: number, k: keyof SignalRow, v: string) => change({ ...f, signals: f.signals.map((s, j) => (j === i ? { ...s, [k]: v } : s)) });
  const setJac = (i: number, j: number, v: string) => {
    const rows = f.signals.map((_, a) => f.coordinates.map((__, b) => jacAt(f, a, b)));
    rows[i][j] = v;
    change({ ...f, jacobian: rows });
  };

  async function submit(e: FormEvent) {
    e.preventDefault();
    setSubmitted(true);
    setServer({});
    setSummary(null);
    const mine = Object.keys(own);
    if (mine.length) {
      setSummary(`Not sent yet: ${mine.length === 1 ? "one value needs" : `${mine.length} values need`} a change, see the message${mine.length === 1 ? "" : "s"} by the field${mine.length === 1 ? "" : "s"}.`);
      setFocusTick((t) => t + 1);
      return;
    }
    setBusy(true);
    try {
      const made = await api("create_nd_mapping", { body: toBody(f) });
      go(`nd-mappings/${made.id}`);
    } catch (err) {
      if (err instanceof ApiError && err.errors.length) {
        const texts: Record<string, unknown> = { name: f.name, task_frame: f.task_frame, cell: f.cell, description: f.description };
        f.signals.forEach((s, i) => (texts[`signals.${i}.expression`] = s.expression));
        const by = serverProblems(err, LABELS, {}, texts);
        const shown = new Set([...(formRef.current?.querySelectorAll<HTMLElement>("[data-field]") ?? [])].map((el) => el.dataset.field as string));
        const placed: Problems = {};
        const unplaced: string[] = [];
        for (const [k, p] of Object.entries(by)) {
          const at = placeOf(k, shown);
          if (at && !(at in placed)) placed[at] = p;
          else if (!at) unplaced.push(p.message);
        }
        setServer(placed);
        const c = Object.keys(placed).length;
        setSummary(
          unplaced.length
            ? `Not saved: ${unplaced.join("; ")}`
            : `Not saved: ${c === 1 ? "one value needs" : `${c} values need`} a change, see the message${c === 1 ? "" : "s"} by the field${c === 1 ? "" : "s"}.`,
        );
        setFocusTick((t) => t + 1);
      } else setSummary(`Not saved: ${messageOf(err)}`);
    } finally {
      setBusy(false);
    }
  }

  const input = (k: string, value: string, onChange: (v: string) => void, props: Record<string, unknown> = {}) => (id: string, describedBy: string) => (
    <input
      id={id}
      name={k}
      value={value}
      aria-describedby={describedBy || undefined}
      aria-invalid={errors[k] ? true : undefined}
      disabled={!can}
      data-write=""
      onChange={(e) => onChange(e.target.value)}
      {...props}
    />
  );
  const numeric = { inputMode: "decimal", autoComplete: "off" };
  const err = (k: string) => (errors[k] ? <ProblemText p={errors[k]} testid={k} /> : undefined);
  const groupError = (k: string) =>
    errors[k] ? (
      <div className="field-error" role="alert" data-field={k} data-error-for={k}>
        <ProblemText p={errors[k]} testid={k} />
      </div>
    ) : (
      <div data-field={k} hidden />
    );

  return (
    <form className="editor" onSubmit={submit} onBlur={() => undefined} noValidate data-testid="nd-mapping-editor" ref={formRef}>
      <div className="examples">
        Start from an example: a peg pressed onto a hole's edge, whose offset in x and y a wrist force sensor feels in both Fx and Fy{" "}
        <button type="button" className="btn small" data-write="" disabled={!can} onClick={() => change(PEG)}>
          Peg in hole
        </button>
      </div>

      <fieldset>
        <legend>1 · The mapping</legend>
        <div className="grid2">
          <Field label="Name" error={err("name")} testid="name" help="How you call this correction on the cell, e.g. “Peg”. One name is one mapping's, of one coordinate or several.">
            {input("name", f.name, (v) => change({ ...f, name: v }), { placeholder: "e.g. Peg" })}
          </Field>
          <Field label="Task frame" error={err("task_frame")} testid="task_frame" help="The frame on your controller in which the part moves.">
            {input("task_frame", f.task_frame, (v) => change({ ...f, task_frame: v }))}
          </Field>
          <Field label="Cell" error={err("cell")} testid="cell" help="The cell whose sensors the channels are.">
            {input("cell", f.cell, (v) => change({ ...f, cell: v }))}
          </Field>
          <Field label="Description" error={err("description")} testid="description" help="Optional: a sentence for whoever looks at this next.">
            {input("description", f.description, (v) => change({ ...f, description: v }))}
          </Field>
        </div>
      </fieldset>

      <fieldset data-testid="nd-coordinates">
        <legend>2 · What moves: {n === 1 ? "one coordinate" : `${n} coordinates`}</legend>
        <p className="muted small fieldset-intro">
          Each coordinate of the part that changes, with the range the robot may correct it by (from the reference, so it contains 0) and how close is
          close enough (left empty: one noise band's worth, through the first guess).
        </p>
        {groupError("coordinates")}
        {f.coordinates.map((c, i) => (
          <div className="nd-row" key={i} role="group" aria-label={`Coordinate ${i + 1}`} data-testid={`coordinate-${i}`}>
            <div className="nd-row-head">
              <b>Coordinate {i + 1}</b>
              {n > 1 && (
                <button
                  type="button"
                  className="btn small link"
                  data-write=""
                  disabled={!can}
                  onClick={() => change({ ...f, coordinates: f.coordinates.filter((_, j) => j !== i), jacobian: f.jacobian.map((r) => r.filter((_, j) => j !== i)) })}
                >
                  Remove coordinate {i + 1}
                </button>
              )}
            </div>
            {groupError(`coordinates.${i}`)}
            <div className="grid5">
              <Field label="Name" error={err(`coordinates.${i}.name`)} testid={`coordinates.${i}.name`}>
                {input(`coordinates.${i}.name`, c.name, (v) => setCoord(i, "name", v), { placeholder: "e.g. x" })}
              </Field>
              <Field label="Unit" error={err(`coordinates.${i}.unit`)} testid={`coordinates.${i}.unit`}>
                {input(`coordinates.${i}.unit`, c.unit, (v) => setCoord(i, "unit", v), { placeholder: "mm or deg" })}
              </Field>
              <Field label="Range from" error={err(`coordinates.${i}.range_lo`)} testid={`coordinates.${i}.range_lo`}>
                {input(`coordinates.${i}.range_lo`, c.range_lo, (v) => setCoord(i, "range_lo", v), numeric)}
              </Field>
              <Field label="Range to" error={err(`coordinates.${i}.range_hi`)} testid={`coordinates.${i}.range_hi`}>
                {input(`coordinates.${i}.range_hi`, c.range_hi, (v) => setCoord(i, "range_hi", v), numeric)}
              </Field>
              <Field label="Tolerance" error={err(`coordinates.${i}.tolerance`)} testid={`coordinates.${i}.tolerance`}>
                {input(`coordinates.${i}.tolerance`, c.tolerance, (v) => setCoord(i, "tolerance", v), { ...numeric, placeholder: "derived" })}
              </Field>
            </div>
          </div>
        ))}
        {n < MAX_COORDINATES && (
          <button
            type="button"
            className="btn small"
            data-write=""
            disabled={!can}
            onClick={() => change({ ...f, coordinates: [...f.coordinates, coordinate(["x", "y", "z", "a", "b", "c"].find((k) => !f.coordinates.some((c) => c.name === k)) ?? "")] })}
          >
            + Add a coordinate
          </button>
        )}
      </fieldset>

      <fieldset data-testid="nd-signals">
        <legend>3 · What the sensors see: {m === 1 ? "one signal" : `${m} signals`}</legend>
        <p className="muted small fieldset-intro">
          At least as many signals as coordinates. Each is a combination of sensor channels (e.g. <code>fx</code> or <code>sensor1 - sensor2</code>)
          with its noise band: the smallest change from the reference that counts as a change.
        </p>
        {groupError("signals")}
        {f.signals.map((s, i) => (
          <div className="nd-row" key={i} role="group" aria-label={`Signal ${i + 1}`} data-testid={`signal-${i}`}>
            <div className="nd-row-head">
              <b>Signal {i + 1}</b>
              {m > 1 && (
                <button
                  type="button"
                  className="btn small link"
                  data-write=""
                  disabled={!can}
                  onClick={() => change({ ...f, signals: f.signals.filter((_, j) => j !== i), jacobian: f.jacobian.filter((_, j) => j !== i) })}
                >
                  Remove signal {i + 1}
                </button>
              )}
            </div>
            {groupError(`signals.${i}`)}
            <div className="grid4">
              <Field label="Name" error={err(`signals.${i}.name`)} testid={`signals.${i}.name`}>
                {input(`signals.${i}.name`, s.name, (v) => setSignal(i, "name", v), { placeholder: `s${i + 1}` })}
              </Field>
              <Field label="Channels (expression)" error={err(`signals.${i}.expression`)} testid={`signals.${i}.expression`}>
                {input(`signals.${i}.expression`, s.expression, (v) => setSignal(i, "expression", v), { placeholder: "e.g. fx", spellCheck: false, autoComplete: "off" })}
              </Field>
              <Field label="Signal unit" error={err(`signals.${i}.unit`)} testid={`signals.${i}.unit`}>
                {input(`signals.${i}.unit`, s.unit, (v) => setSignal(i, "unit", v))}
              </Field>
              <Field label="Noise band ±" error={err(`signals.${i}.noise_band`)} testid={`signals.${i}.noise_band`}>
                {input(`signals.${i}.noise_band`, s.noise_band, (v) => setSignal(i, "noise_band", v), numeric)}
              </Field>
            </div>
          </div>
        ))}
        {m < MAX_SIGNALS && (
          <button type="button" className="btn small" data-write="" disabled={!can} onClick={() => change({ ...f, signals: [...f.signals, signal("")] })}>
            + Add a signal
          </button>
        )}
      </fieldset>

      <fieldset>
        <legend>4 · How the robot corrects</legend>
        <div className="grid2">
          <div className="field">
            <label className="check">
              <input
                type="checkbox"
                checked={f.motion_alters_signal}
                disabled={!can}
                data-write=""
                onChange={(e) => change({ ...f, motion_alters_signal: e.target.checked })}
              />
              The robot's motion alters the signals (a corrective loop lines the part up)
            </label>
            <div className="field-help">Off: the sensors look at the part before the robot moves, and one estimate per cycle is all there is.</div>
          </div>
          <Field label="Most moves of one corrective loop" error={err("max_loop_steps")} testid="max_loop_steps">
            {input("max_loop_steps", f.max_loop_steps, (v) => change({ ...f, max_loop_steps: v }), { inputMode: "numeric" })}
          </Field>
        </div>
      </fieldset>

      <fieldset data-testid="nd-jacobian">
        <legend>5 · First guess (optional)</legend>
        <label className="check">
          <input type="checkbox" checked={f.jacobian_given} disabled={!can} data-write="" onChange={(e) => change({ ...f, jacobian_given: e.target.checked })} />
          Give a first guess of how much each signal changes per unit of each coordinate
        </label>
        <div className="field-help">
          Until enough tuples are learned (n + 2), the estimate is this guess's straight-line inverse. Left out: 1 on the diagonal (signal i moves by 1
          per unit of coordinate i), 0 elsewhere. It must see every coordinate.
        </div>
        {groupError("initial_jacobian")}
        {f.jacobian_given && (
          <div className="table-scroll" role="region" aria-label="First guess" tabIndex={0}>
            <table className="table compact jacobian">
              <thead>
                <tr>
                  <th scope="col">Signal change per</th>
                  {f.coordinates.map((c, j) => (
                    <th scope="col" key={j}>
                      {c.name || `coordinate ${j + 1}`} ({c.unit || "unit"})
                    </th>
                  ))}
                </tr>
              </thead>
              <tbody>
                {f.signals.map((s, i) => (
                  <tr key={i}>
                    <th scope="row">{s.name || s.expression || `signal ${i + 1}`}</th>
                    {f.coordinates.map((c, j) => {
                      const k = `initial_jacobian.${i}.${j}`;
                      return (
                        <td key={j}>
                          <Field label={<span className="sr-only">{`${s.name || `signal ${i + 1}`} per ${c.name || `coordinate ${j + 1}`}`}</span>} error={err(k)} testid={k}>
                            {input(k, jacAt(f, i, j), (v) => setJac(i, j, v), numeric)}
                          </Field>
                        </td>
                      );
                    })}
                  </tr>
                ))}
              </tbody>
            </table>
          </div>
        )}
      </fieldset>

      {summary && (
        <Notice kind="error" title="The mapping was not created">
          <span data-testid="form-summary">{summary}</span>
        </Notice>
      )}
      <div className="actions">
        <WriteButton type="submit" className="btn primary wrap" busy={busy} onMouseDown={(e) => e.preventDefault()} data-testid="create-nd-mapping">
          Create mapping of {n === 1 ? "one coordinate" : `${n} coordinates`} from {m === 1 ? "one signal" : `${m} signals`}
        </WriteButton>
        <button type="button" className="btn" data-nav="" onClick={() => go("mappings")}>
          Cancel
        </button>
      </div>
    </form>
  );
}
