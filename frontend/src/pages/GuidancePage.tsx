import { useState } from "react";
import { allMappings, api, messageOf, type ApiEvent, type Attempt, type GuidanceStep, type Mapping } from "../api/client";
import { Explain, Loading, Notice, WriteButton } from "../components/ui";
import { ago, qty, when } from "../format";
import { usePending } from "../guidance";
import { useCan, useEvents, useNow, useResource } from "../hooks";

const TITLE: Record<string, string> = {
  check: "Check the position",
  guide: "Guide the robot by hand",
  confirm: "Confirm the found position",
};

/** The one-line instruction of a step, in the words of the cell. */
export function instruction(step: Pick<GuidanceStep, "kind" | "prompt">, a?: Attempt, unit = ""): string {
  if (step.kind === "check") return "The robot is at the estimated position. Is the gripper over the part?";
  if (step.kind === "guide") return "Jog the robot onto the part, then press Confirm.";
  if (step.kind === "confirm")
    return a?.found_x != null
      ? `The robot found the part ${qty(a.found_x, unit)} from the reference. Is the gripper over the part?`
      : "The robot reports where it found the part. Is the gripper over the part?";
  const text = step.prompt.replace(/^[^:]+: /, "");
  return text.charAt(0).toUpperCase() + text.slice(1);
}

/** What happens now, after an answer, in words. */
function afterAnswer(a: Attempt, m: Mapping | undefined): { text: string; kind: "ok" | "info" | "warn" } {
  const u = m?.unit ?? "";
  switch (a.state) {
    case "learned":
      return a.right_first_time
        ? { kind: "ok", text: `Learned: the estimate ${qty(a.x_est, u)} was right. The change function now includes this point and the robot carries on.` }
        : { kind: "ok", text: `Learned: the part was at ${qty(a.found_x, u)} from the reference. The change function now includes this point${a.tuple_id ? ` (#${a.tuple_id})` : ""}.` };
    case "awaiting_guidance":
      return a.guidance === "manual"
        ? { kind: "info", text: "Next: guide the robot onto the part by hand. A new step “Guide the robot by hand” is waiting for you." }
        : { kind: "info", text: "Next: the robot searches for the part by itself, then reports where it found it." };
    case "awaiting_position":
      return { kind: "info", text: "Thank you. The controller now reads where the robot stands and reports it; ChangeCal learns that position." };
    case "awaiting_confirmation":
      return { kind: "info", text: `The controller reports the part at ${qty(a.found_x, u)} from the reference. A step “Confirm the found position” is waiting.` };
    case "awaiting_check":
      return { kind: "info", text: a.next_action };
    case "rejected":
      return { kind: "warn", text: "Rejected: nothing is learned from this attempt. The controller sees the rejection and carries on with the next part." };
    case "cancelled":
      return { kind: "warn", text: "The controller cancelled this attempt; nothing is learned from it." };
    default:
      return { kind: "info", text: a.next_action };
  }
}

interface Answered {
  step: GuidanceStep;
  answer: string;
  /** The attempt right after the answer, and as it is now (the controller moves it on). */
  attempt: Attempt;
  current: Attempt;
  at: string;
}

export function GuidancePage() {
  const { steps, loaded, reload, sound, setSound, fresh } = usePending();
  const freshIds = new Set(fresh.map((s) => s.id));
  const mappings = useResource((signal) => allMappings({ includeDeleted: true, signal }), []);
  const [answered, setAnswered] = useState<Answered[]>([]);
  const byId = new Map((mappings.data ?? []).map((m) => [m.id, m]));
  // the queue comes a page at a time (the oldest first); the mappings count what waits in all
  const waiting = (mappings.data ?? []).reduce((n, m) => n + (m.deleted_at ? 0 : m.pending_steps), 0);

  // keep "what happened next" current: the attempt moves on as the controller reports
  useEvents(
    async (ev: ApiEvent) => {
      const hit = answered.find((x) => x.attempt.id === ev.subject_id);
      if (!hit) return;
      try {
        const a = await api("get_attempt", { path: { attempt_id: hit.attempt.id } });
        setAnswered((old) => old.map((x) => (x.attempt.id === a.id ? { ...x, current: a } : x)));
      } catch {
        /* shown as it was */
      }
    },
    (ev) => ev.subject === "attempt",
  );

  return (
    <div className="guidance-page" data-testid="guidance-page">
      <header className="page-head">
        <div>
          <h1>Guidance</h1>
          <p className="muted">
            Steps where the robot waits for a person: checking whether it is at the part, guiding it there by hand, confirming a position before it is
            learned. The robot controller keeps asking ChangeCal and carries on as soon as you answer. A sound and a notice announce each new step.
          </p>
        </div>
        <div className="head-side">
          <label className="check">
            <input type="checkbox" data-nav="" checked={sound} onChange={(e) => setSound(e.target.checked)} data-testid="sound-toggle" /> Sound on
          </label>
        </div>
      </header>

      {!loaded ? (
        <Loading what="Loading the steps" />
      ) : steps.length === 0 ? (
        <Notice kind="ok" title="Nothing waits for you">
          <span data-testid="no-steps">When the robot needs a person, the step appears here at once, with a sound.</span>
        </Notice>
      ) : (
        <>
        {waiting > steps.length && (
          <Notice kind="warn" title={`The oldest ${steps.length} of ${waiting} steps`}>
            <span data-testid="more-steps">
              Answer these first; the next ones appear as these are answered. Attempts that wait longer than the service's timeout are cancelled by
              themselves.
            </span>
          </Notice>
        )}
        <ol className="step-list" data-testid="pending-steps">
          {steps.map((st) => (
            <StepCard
              key={st.id}
              step={st}
              mapping={byId.get(st.mapping_id)}
              fresh={freshIds.has(st.id)}
              onAnswered={(answer, attempt) => {
                setAnswered((old) => [
                  { step: st, answer, attempt, current: attempt, at: new Date().toISOString() },
                  ...old.map((x) => (x.attempt.id === attempt.id ? { ...x, current: attempt } : x)),
                ].slice(0, 20));
                reload();
              }}
            />
          ))}
        </ol>
        </>
      )}

      {answered.length > 0 && (
        <section className="card" data-testid="answered">
          <h2>Answered here</h2>
          <ul className="answered-list">
            {answered.map((x, i) => {
              const m = byId.get(x.step.mapping_id);
              const next = afterAnswer(x.attempt, m);
              const newest = answered.findIndex((y) => y.attempt.id === x.attempt.id) === i;
              const moved = newest && (x.current.state !== x.attempt.state || x.current.updated_at !== x.attempt.updated_at);
              return (
                <li key={`${x.step.id}-${i}`} className={`answered ${next.kind}`} data-answered-attempt={x.attempt.id}>
                  <div>
                    <b>{byId.get(x.step.mapping_id)?.name ?? `Mapping ${x.step.mapping_id}`}</b> · attempt #{x.attempt.number} · {TITLE[x.step.kind] ?? x.step.kind} · you
                    answered <b>{x.answer}</b> at {when(x.at)}
                  </div>
                  <div className="next" data-testid="after-answer">
                    {next.text}
                  </div>
                  {moved && (
                    <div className="muted" data-testid="attempt-now">
                      Now: {x.current.state.replace(/_/g, " ")} — {afterAnswer(x.current, m).text}
                    </div>
                  )}
                </li>
              );
            })}
          </ul>
        </section>
      )}

      <Explain summary="What each step means">
        <ul>
          <li>
            <b>Check the position</b> — the robot moved to where ChangeCal estimated the part. Look: is the gripper over the part? <i>Yes</i> teaches
            ChangeCal that its estimate was right. <i>No</i> means you will guide the robot by hand (or, where the robot has a search routine, let it search).
          </li>
          <li>
            <b>Guide the robot by hand</b> — jog the robot onto the part with the teach pendant, then press <i>Confirm</i>. The controller reads the
            robot's position and ChangeCal learns it. <i>Reject</i> gives the attempt up, and nothing is learned.
          </li>
          <li>
            <b>Confirm the found position</b> — the robot reports where it found the part. <i>Confirm</i> if the gripper is over the part: the point
            is learned. <i>Reject</i> if not: nothing is learned.
          </li>
        </ul>
      </Explain>
    </div>
  );
}

function StepCard({
  step,
  mapping,
  onAnswered,
  fresh,
}: {
  step: GuidanceStep;
  mapping: Mapping | undefined;
  onAnswered: (answer: string, a: Attempt) => void;
  fresh: boolean;
}) {
  const now = useNow(5000);
  const attempt = useResource((signal) => api("get_attempt", { path: { attempt_id: step.attempt_id }, signal }), [step.attempt_id]);
  const [busy, setBusy] = useState<string | null>(null);
  const [error, setError] = useState<string | null>(null);
  const a = attempt.data;
  const u = mapping?.unit ?? "";
  const canAnswer = useCan("controller");

  async function answer(label: string, call: () => Promise<Attempt>) {
    setBusy(label);
    setError(null);
    try {
      const result = await call();
      onAnswered(label, result);
    } catch (e) {
      setError(messageOf(e));
      setBusy(null);
    }
  }
  const id = { path: { attempt_id: step.attempt_id } };

  return (
    <li className={`step-card kind-${step.kind}${fresh ? " fresh" : ""}`} data-step={step.id} data-kind={step.kind} data-attempt={step.attempt_id}>
      <div className="step-head">
        <span className="badge wait">{TITLE[step.kind] ?? step.kind}</span>
        <b>{mapping?.name ?? `Mapping ${step.mapping_id}`}</b>
        <span className="muted">
          attempt #{step.attempt_number} · waiting since {when(step.created_at)} ({ago(step.created_at, now)})
        </span>
      </div>
      <p className="instruction" data-testid="instruction">
        {instruction(step, a, u)}
      </p>
      {a && (
        <p className="muted">
          {step.kind === "check" && (
            <>
              ChangeCal estimated the part {qty(a.x_est, u)} from the reference{a.clamped ? " (cut to the allowed range)" : ""}, so the robot went to{" "}
              {qty(a.p_est, u, { sign: false })}. Expected error ±{qty(a.expected_error, u, { sign: false })}.
            </>
          )}
          {step.kind === "guide" && (
            <>
              The estimate {qty(a.x_est, u)} was wrong. Use the teach pendant to bring the gripper over the part. When you press Confirm, the controller
              reads where the robot stands and ChangeCal learns that position. Reject if the part cannot be reached: nothing is learned.
            </>
          )}
          {step.kind === "confirm" && (
            <>
              Found at {qty(a.found_position, u, { sign: false })}, i.e. {qty(a.found_x, u)} from the reference (the estimate was {qty(a.x_est, u)}). Confirm
              only if the gripper is over the part.
            </>
          )}
        </p>
      )}
      <div className="actions">
        {step.kind === "check" && (
          <>
            <WriteButton
              role="controller"
              className="btn primary"
              busy={busy === "Yes"}
              data-answer="yes"
              onClick={() => answer("Yes", () => api("check_attempt", { ...id, body: { right: true } }))}
            >
              Yes, it is over the part
            </WriteButton>
            <WriteButton
              role="controller"
              className="btn"
              busy={busy === "No"}
              data-answer="no"
              onClick={() => answer("No, guide it by hand", () => api("check_attempt", { ...id, body: { right: false, guidance: "manual" } }))}
            >
              No — I will guide it by hand
            </WriteButton>
            <WriteButton
              role="controller"
              className="btn link"
              busy={busy === "No, search"}
              data-answer="search"
              title="The robot runs its own search for the part, then reports where it found it"
              onClick={() => answer("No, let it search", () => api("check_attempt", { ...id, body: { right: false, guidance: "search" } }))}
            >
              No — let the robot search
            </WriteButton>
          </>
        )}
        {(step.kind === "guide" || step.kind === "confirm") && (
          <>
            <WriteButton
              className="btn primary"
              busy={busy === "Confirm"}
              data-answer="confirm"
              onClick={() => answer("Confirm", () => api("confirm_attempt", id))}
            >
              {step.kind === "guide" ? "Confirm: the robot is on the part" : "Confirm: learn this position"}
            </WriteButton>
            <WriteButton
              className="btn danger"
              busy={busy === "Reject"}
              data-answer="reject"
              onClick={() => answer("Reject", () => api("reject_attempt", { ...id, body: { reason: "" } }))}
            >
              {step.kind === "guide" ? "Reject: give this attempt up" : "Reject: do not learn it"}
            </WriteButton>
          </>
        )}
      </div>
      {!canAnswer && <div className="muted small">Answering needs a controller or operator token; you are signed in as a viewer.</div>}
      {error && <Notice kind="error">{error}</Notice>}
    </li>
  );
}
