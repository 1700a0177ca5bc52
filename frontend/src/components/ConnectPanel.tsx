import { useEffect, useRef, useState } from "react";
import { api, ApiError, type LatestReadings, type Mapping } from "../api/client";
import { ago, when } from "../format";
import { useLiveRefresh, useNow, useResource, useSession } from "../hooks";

/** What the integrator replaces in the calls when the service requires tokens. */
export const TOKEN_PLACEHOLDER = "<your controller token>";
const POLL_MS = 3000;

type Readings = Record<string, number>;

/** A reading as the calls show it: at most 6 significant digits ("99.5714", "412"). */
function n(v: number): string {
  return String(Number(v.toPrecision(6)));
}

function json(readings: Readings): string {
  return `{${Object.entries(readings)
    .map(([k, v]) => `"${k}": ${n(v)}`)
    .join(", ")}}`;
}

/** The first term of a signal in its canonical form ("2*force", "sensor1 - sensor2"): its channel and coefficient. */
function firstTerm(signal: string): { channel: string; coefficient: number } | null {
  const m = /^\s*(-)?\s*(?:((?:\d+\.?\d*|\.\d+)(?:e[+-]?\d+)?)\s*\*\s*)?([A-Za-z_][A-Za-z0-9_]*)\s*(?:$|[+-])/i.exec(signal);
  if (!m) return null;
  const coefficient = (m[1] ? -1 : 1) * (m[2] ? Number(m[2]) : 1);
  return Number.isFinite(coefficient) && coefficient !== 0 ? { channel: m[3], coefficient } : null;
}

/** The page's own address: where the browser reached the service (no hash, no index.html). */
export function baseUrl(): string {
  return `${window.location.origin}${window.location.pathname.replace(/\/[^/]*$/, "")}`;
}

interface Step {
  key: string;
  title: string;
  lines: string[];
}

function curlSteps(m: Mapping, base: string, tokens: boolean, atRef: Readings | null, off: Readings | null, latest: Readings | null): Step[] {
  const auth = tokens ? ` \\\n  -H "Authorization: Bearer $TOKEN"` : "";
  const post = (path: string, body: string) =>
    `curl -sS --fail-with-body -w '\\n' -X POST "$API${path}" \\\n  -H 'content-type: application/json'${auth} \\\n  -d '${body}'`;
  const id = m.id;
  const steps: Step[] = [
    {
      key: "setup",
      title: "First, in the shell: where the service is" + (tokens ? ", and your token" : ""),
      lines: [
        `API=${base}/api/v1`,
        ...(tokens ? [`TOKEN='${TOKEN_PLACEHOLDER}'   # replace: a token of the controller role`] : []),
        `idof() { python3 -c 'import json, sys; print(json.load(sys.stdin)["id"])'; }`,
      ],
    },
  ];
  if (!atRef) {
    const readings = latest ? json(latest) : `{${m.channels.map((c) => `"${c}": <${c} reading>`).join(", ")}}`;
    steps.push({
      key: "reference",
      title: "Record the reference (needs the operator role): the robot at p_ref, the part where it should be",
      lines: [post(`/mappings/${id}/reference`, `{"position": <p_ref>, "readings": ${readings}}`)],
    });
    return steps;
  }
  const est = off ?? atRef;
  steps.push({
    key: "estimate",
    title: `An estimate only (nothing is learned${off ? "; the example reading is three noise bands off the reference's" : ""}): → change_detected, x_est, p_est, expected_error, readings_advised`,
    lines: [post(`/mappings/${id}/estimate`, `{"readings": ${json(est)}}`)],
  });
  if (!m.motion_alters_signal) {
    const pRef = n(m.reference!.position);
    steps.push(
      {
        key: "attempt",
        title: "An attempt: its p_est is where to move; then check whether the robot is at the part",
        lines: [`R=$(${post(`/mappings/${id}/attempts`, `{"readings": ${json(atRef)}}`)}) && echo "$R"`, `A=$(echo "$R" | idof)`],
      },
      {
        key: "right",
        title: "The grasp held (right first time): the estimate is learned",
        lines: [post(`/attempts/$A/check`, `{"right": true}`)],
      },
      {
        key: "wrong",
        title: "Or it did not: the robot searches, then says where it found the part (absolute, like p_ref): learned",
        lines: [post(`/attempts/$A/check`, `{"right": false, "guidance": "search"}`), post(`/attempts/$A/position`, `{"position": ${pRef}}`)],
      },
    );
  } else {
    steps.push(
      {
        key: "loop",
        title: `A corrective loop${off ? " (the example reading is three noise bands off the reference's)" : ""}: its move is the first relative move to make`,
        lines: [`R=$(${post(`/mappings/${id}/loops`, `{"readings": ${json(off ?? atRef)}}`)}) && echo "$R"`, `L=$(echo "$R" | idof)`],
      },
      {
        key: "loop-readings",
        title: "After each move, the new readings: → the next move, or move null once aligned (then after_move 2, 3, … while it moves)",
        lines: [post(`/loops/$L/readings`, `{"readings": ${json(atRef)}, "after_move": 1}`)],
      },
    );
  }
  steps.push({
    key: "reference-check",
    title: "A reference check, with the part at the reference: an offset beyond the noise band is drift",
    lines: [post(`/mappings/${id}/reference/check`, `{"readings": ${json(atRef)}}`)],
  });
  return steps;
}

function pythonSnippet(m: Mapping, base: string, tokens: boolean, atRef: Readings, off: Readings | null): string {
  const head = [
    "from changecal.sdk import ChangeCal   # backend/changecal/sdk.py: needs only httpx",
    "",
    `URL = "${base}"`,
    `TOKEN = ${tokens ? `"${TOKEN_PLACEHOLDER}"   # replace: a token of the controller role` : "None          # this service needs no token"}`,
    `MAPPING = ${m.id}                    # ${JSON.stringify(m.name)}: its name works too`,
    `AT_REFERENCE = ${json(atRef)}   # the reference's readings`,
  ];
  if (!m.motion_alters_signal) {
    return [
      ...head,
      "",
      "def read_sensors():",
      '    """Your sensors\' readings now (here: the reference\'s, the part where it should be)."""',
      "    return AT_REFERENCE",
      "",
      "def move_to(position):",
      '    print(f"move to {position:.6g}")   # your robot\'s move',
      "",
      "with ChangeCal(URL, token=TOKEN) as cc:",
      "    print(cc.get_correction(MAPPING, read_sensors()))   # an estimate only: nothing is learned",
      "    attempt = cc.attempt(MAPPING, read_sensors())",
      "    move_to(attempt.p_est)",
      "    grasp_held = True                                     # your robot's check",
      "    if grasp_held:",
      "        attempt.right()                                   # the estimate is learned",
      "    else:",
      '        attempt.wrong(guidance="search")                 # or "manual": a person guides the robot',
      `        attempt.found(${n(m.reference!.position)})                              # where the search found the part: learned`,
      "    print(attempt)",
      "    print(cc.check_reference(MAPPING, AT_REFERENCE))      # with the part at the reference",
    ].join("\n");
  }
  return [
    ...head,
    `OFF_REFERENCE = ${json(off ?? atRef)}   # an example: the part turned or pushed`,
    "",
    "readings = iter([OFF_REFERENCE])",
    "",
    "def read_sensors():",
    '    """Your sensors\' readings now (here: off the reference, then back at it)."""',
    "    return next(readings, AT_REFERENCE)",
    "",
    "def move_by(delta):",
    '    print(f"move by {delta:+.6g}")     # your robot\'s relative move',
    "",
    "with ChangeCal(URL, token=TOKEN) as cc:",
    "    print(cc.get_correction(MAPPING, OFF_REFERENCE))      # an estimate only: nothing is learned",
    "    loop = cc.corrective_loop(MAPPING, read_sensors())",
    "    print(loop.run(move_by, read_sensors))               # moves until aligned; or: for move in loop: ...; loop.observe(...)",
    "    print(cc.check_reference(MAPPING, AT_REFERENCE))      # with the part at the reference",
  ].join("\n");
}

async function copyText(text: string): Promise<boolean> {
  try {
    if (navigator.clipboard && window.isSecureContext) {
      await navigator.clipboard.writeText(text);
      return true;
    }
  } catch {
    /* fall back below */
  }
  const area = document.createElement("textarea");
  area.value = text;
  area.setAttribute("readonly", "");
  area.style.position = "fixed";
  area.style.opacity = "0";
  document.body.appendChild(area);
  area.select();
  let done = false;
  try {
    done = document.execCommand("copy");
  } catch {
    done = false;
  }
  area.remove();
  return done;
}

function CopyButton({ text, label = "Copy" }: { text: string; label?: string }) {
  const [state, setState] = useState<"idle" | "copied" | "failed">("idle");
  const timer = useRef<number | undefined>(undefined);
  useEffect(() => () => window.clearTimeout(timer.current), []);
  return (
    <button
      type="button"
      className="btn small copy"
      data-copy=""
      data-nav=""
      onClick={async () => {
        setState((await copyText(text)) ? "copied" : "failed");
        window.clearTimeout(timer.current);
        timer.current = window.setTimeout(() => setState("idle"), 2000);
      }}
    >
      {state === "copied" ? "Copied" : state === "failed" ? "Select and copy by hand" : label}
    </button>
  );
}

function Code({ text, testid, step }: { text: string; testid: string; step?: string }) {
  return (
    <div className="code-block">
      <pre data-testid={testid} data-curl-step={step}>
        {text}
      </pre>
      <CopyButton text={text} />
    </div>
  );
}

/** The newest readings a controller sent for the mapping; null while none (the service answers 404). */
function useLatest(id: number) {
  const latest = useResource<LatestReadings | null>(
    (signal) =>
      api("get_latest_readings", { path: { mapping_id: id }, signal }).catch((e: unknown) => {
        if (e instanceof ApiError && e.status === 404) return null;
        throw e;
      }),
    [id],
  );
  // readings arrive with estimates too, which write no event: poll, and follow the stream
  useLiveRefresh(latest.reload, (ev) => ev.mapping_id === id && /^(attempt|loop|reference)\./.test(ev.kind), 150);
  const reload = latest.reload;
  useEffect(() => {
    const t = window.setInterval(reload, POLL_MS);
    return () => window.clearInterval(t);
  }, [reload]);
  return latest;
}

/**
 * "Connect your controller": the calls for this mapping, exactly as they work against this
 * service (its address, id, channels and the reference's readings), in curl and in Python with
 * the SDK, a link to the API page, and when the controller last sent readings.
 */
export function ConnectPanel({ mapping: m }: { mapping: Mapping }) {
  const { who } = useSession();
  const tokens = who.tokens_required;
  const base = baseUrl();
  const latest = useLatest(m.id);
  const now = useNow(1000);
  const last = latest.data;
  const [open, setOpen] = useState<boolean | null>(null);
  const [lang, setLang] = useState<"curl" | "python">("curl");
  // open by itself while no reading has come, except on a phone's screen (a controller is not
  // set up from a phone; there the panel would push the tabs a screen down)
  const wide = typeof window === "undefined" || window.matchMedia("(min-width: 700px)").matches;
  const isOpen = open ?? (latest.data === null && !m.deleted_at && wide);

  const ref = m.reference?.readings ?? null;
  const atRef: Readings | null = ref ? Object.fromEntries(m.channels.map((c) => [c, ref[c] ?? 0])) : null;
  // off the reference: the first term's channel moved so that the signal changes by 3 noise bands
  const term = firstTerm(m.signal);
  const off: Readings | null =
    atRef && term && term.channel in atRef ? { ...atRef, [term.channel]: atRef[term.channel] + (3 * m.noise_band) / term.coefficient } : null;
  const steps = curlSteps(m, base, tokens, atRef, off, last?.readings ?? null);

  return (
    <details
      className="card connect"
      data-testid="connect-panel"
      open={isOpen}
      onToggle={(e) => setOpen((e.currentTarget as HTMLDetailsElement).open)}
    >
      <summary>
        <h2>Connect your controller</h2>
        <span className="connect-last" data-testid="last-reading" data-at={last?.at ?? ""} aria-live="polite">
          Last reading received:{" "}
          {latest.data === undefined ? (
            latest.error ? (
              <span className="muted">cannot be read</span>
            ) : (
              <span className="muted">…</span>
            )
          ) : last ? (
            <b title={when(last.at)}>{ago(last.at, now)}</b>
          ) : (
            <b>none yet</b>
          )}
          {last && (
            <span className="muted">
              {" "}
              ({last.source.replace("_", " ")}: {Object.entries(last.readings).map(([k, v]) => `${k} = ${n(v)}`).join(", ")})
            </span>
          )}
        </span>
      </summary>
      <div className="connect-body">
        <p className="muted">
          The calls for <b>{m.name}</b> (mapping id <code>{m.id}</code>, channel{m.channels.length === 1 ? "" : "s"}{" "}
          {m.channels.map((c, i) => (
            <span key={c}>
              {i > 0 ? ", " : ""}
              <code>{c}</code>
            </span>
          ))}
          ) against this
          service at <code data-testid="connect-base">{base}</code>. Put your sensors' readings in place of the example ones
          {atRef ? " (the reference's: the part where it should be, so running them teaches only what the mapping knows: no change at the reference)" : ""}
          {tokens ? (
            <>
              {" "}
              and replace <code>{TOKEN_PLACEHOLDER}</code> with a token of the controller role (<code>changecal tokens create --name cell --role controller</code>)
            </>
          ) : null}
          . Every route, its fields and its errors: <a href={`${base}/docs`} target="_blank" rel="noopener noreferrer" data-testid="docs-link">the API page (/docs)</a>.
        </p>
        {!atRef && (
          <p className="warn-text" data-testid="connect-no-reference">
            No reference yet: record it first (here, or under the Reference tab); then this panel shows the estimate,{" "}
            {m.motion_alters_signal ? "corrective loop" : "attempt"} and reference check calls with the reference's readings. Replace the{" "}
            <code>&lt;…&gt;</code> values.
          </p>
        )}
        <div className="seg" role="tablist" aria-label="Language">
          {(["curl", "python"] as const).map((l) => (
            <button key={l} type="button" role="tab" aria-selected={lang === l} className={`btn small${lang === l ? " primary" : ""}`} onClick={() => setLang(l)} data-lang={l} data-nav="">
              {l === "curl" ? "curl" : "Python (SDK)"}
            </button>
          ))}
        </div>
        {lang === "curl" ? (
          <div className="connect-steps-box" tabIndex={0} role="region" aria-label={`The ${steps.length} calls, in order`}>
            <ol className="connect-steps" data-testid="curl-steps">
              {steps.map((s) => (
                <li key={s.key}>
                  <div className="small">{s.title}</div>
                  <Code text={s.lines.join("\n")} testid="curl" step={s.key} />
                </li>
              ))}
            </ol>
          </div>
        ) : atRef ? (
          <div className="connect-steps-box" tabIndex={0} role="region" aria-label="The Python example">
            <Code text={pythonSnippet(m, base, tokens, atRef, off)} testid="python" />
          </div>
        ) : (
          <p className="muted">The Python example needs the reference's readings: record the reference first.</p>
        )}
        {m.motion_alters_signal ? (
          <p className="muted small">
            A loop's <code>move</code> is relative, in {m.unit === "deg" ? "degrees" : m.unit}, along the mapping's coordinate. Send an{" "}
            <code>Idempotency-Key</code> header with each POST so that a retry changes nothing (the SDK does).
          </p>
        ) : (
          <p className="muted small">
            Several readings per channel (a list, <code>[412, 413, 411]</code>) are combined; the answer's <code>readings_advised</code> says how many
            the tolerance asks for. Send an <code>Idempotency-Key</code> header with each POST so that a retry changes nothing (the SDK does).
          </p>
        )}
      </div>
    </details>
  );
}
