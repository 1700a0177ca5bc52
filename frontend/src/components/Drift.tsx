// Drift: the warning on a mapping, its history, the policies, and drift events in plain words.
import { useState, type ReactNode } from "react";
import { api, messageOf, type ApiEvent, type DriftAction, type DriftEpisode, type Mapping, type Tuple } from "../api/client";
import { ago, num, qty, sig, when } from "../format";
import { useCan, useLiveRefresh, useNow, useResource } from "../hooks";
import { Notice, WriteButton } from "./ui";

/** The monitor's alarm threshold, in σ (backend/changecal: the CUSUM alarms above it). */
export const DRIFT_THRESHOLD = 6;

export const POLICIES: { value: string; label: string; short: string; help: string }[] = [
  {
    value: "auto",
    label: "Re-reference and re-learn automatically (recommended)",
    short: "auto",
    help:
      "When the learned points show that the whole signal has shifted (the sensor was knocked, or has warmed up), ChangeCal records the " +
      "reference again by that shift and re-learns the points since the drift began without it. If a shift does not explain it, newer " +
      "points outweigh older ones until they agree. Every step is shown on the mapping's page.",
  },
  {
    value: "none",
    label: "Only warn (the paper's method: every point counts alike)",
    short: "none",
    help:
      "Every learned point counts alike, as in the paper. A drift is detected and shown on the mapping's page, but nothing is changed: " +
      "you decide what to do (record the reference again, discard points, or dismiss the warning).",
  },
  {
    value: "window",
    label: "Use only the newest points (a window)",
    short: "window",
    help:
      "Only the newest learned points are used, and optionally only those younger than an age. Older points drop out by themselves, " +
      "so after a drift the function follows the sensor within about one window of cycles. A small window follows faster but is noisier.",
  },
  {
    value: "forgetting",
    label: "Let older points weigh less (forgetting)",
    short: "forgetting",
    help:
      "Every point counts, but a point weighs half as much for every so many newer ones (the half-life). The function follows a " +
      "drifting sensor smoothly; a short half-life follows faster but is noisier.",
  },
];

export function policyInfo(value: string) {
  return POLICIES.find((p) => p.value === value) ?? { value, label: value, short: value, help: "" };
}

const ACTIONS: Record<string, string> = {
  re_referenced: "Re-referenced",
  down_weighted: "Older points weigh less",
  retired: "Points retired",
  reported: "Reported",
  resolved: "Resolved",
  dismissed: "Dismissed",
};

function sentence(text: string): string {
  const t = text.trim();
  return t ? `${t[0].toUpperCase()}${t.slice(1).replace(/[.\s]+$/, "")}.` : "";
}

/** The tuples a drift episode touched: learned since it began, or retired / re-learned because of it. */
export function affectedBy(t: Pick<Tuple, "id" | "note" | "discard_reason">, ep: Pick<DriftEpisode, "id" | "since_tuple_id">): boolean {
  if (ep.since_tuple_id != null && t.id >= ep.since_tuple_id) return true;
  const mention = new RegExp(`\\bepisode ${ep.id}\\b`);
  return mention.test(t.note ?? "") || mention.test(t.discard_reason ?? "");
}

export function affectedLink(mappingId: number, ep: DriftEpisode): string {
  return `#/mappings/${mappingId}/function?drift=${ep.id}`;
}

function sourceText(ep: DriftEpisode): string {
  return ep.source === "reference_check" ? "by a reference check" : `${ep.residuals} point${ep.residuals === 1 ? "" : "s"} in a row`;
}

/** "+29.9 mm (+14.9 counts)": in task units and in the mapping's signal_unit */
export function driftSize(ep: Pick<DriftEpisode, "offset_x" | "offset_s" | "unit">, signalUnit = "signal units"): string {
  return `${qty(ep.offset_x, ep.unit)} (${sig(ep.offset_s)} ${signalUnit})`;
}

function Actions({ actions }: { actions: DriftAction[] }) {
  if (!actions.length) return null;
  return (
    <ol className="drift-actions" data-testid="drift-actions">
      {actions.map((a, i) => (
        <li key={i} data-action={a.action}>
          <span className="muted">{when(a.at)}</span> <b>{ACTIONS[a.action] ?? a.action}</b>
          {a.message && <> — {sentence(a.message)}</>}
        </li>
      ))}
    </ol>
  );
}

function Fact({ label, children, testid, big }: { label: string; children: ReactNode; testid?: string; big?: boolean }) {
  return (
    <div className={`drift-fact${big ? " big" : ""}`} data-testid={testid}>
      <div className="drift-fact-label">{label}</div>
      <div className="drift-fact-value">{children}</div>
    </div>
  );
}

/** The warning on the mapping's page while a drift episode is open; an operator can dismiss it. */
export function DriftBanner({ mapping, onChanged }: { mapping: Mapping; onChanged: () => void }) {
  const now = useNow(5000);
  const can = useCan("operator");
  const [asking, setAsking] = useState(false);
  const [reason, setReason] = useState("");
  const [busy, setBusy] = useState(false);
  const [error, setError] = useState<string | null>(null);
  const [done, setDone] = useState<DriftEpisode | null>(null);
  const ep = mapping.drift;

  if (!ep) {
    if (!done) return null;
    return (
      <Notice kind="ok" title="Drift warning dismissed">
        <span data-testid="drift-dismissed">
          Episode #{done.id} is closed{done.resolution ? `: “${done.resolution}”` : ""}. It stays in the{" "}
          <a href={`#/mappings/${mapping.id}/history`}>drift history</a>; the drift monitor starts afresh.
        </span>{" "}
        <button className="btn small link" data-nav="" onClick={() => setDone(null)}>
          OK
        </button>
      </Notice>
    );
  }

  async function dismiss() {
    if (!ep) return;
    setBusy(true);
    setError(null);
    try {
      const out = await api("dismiss_drift", { path: { episode_id: ep.id }, body: { reason: reason.trim() } });
      setDone(out);
      setAsking(false);
      setReason("");
      onChanged();
    } catch (e) {
      setError(messageOf(e));
    } finally {
      setBusy(false);
    }
  }

  const unit = ep.unit;
  return (
    <section className="drift-banner" role="alert" data-testid="drift-banner" data-episode={ep.id} data-kind={ep.kind}>
      <div className="drift-title">
        <svg width="22" height="22" viewBox="0 0 24 24" aria-hidden="true">
          <path d="M12 2 1 21h22L12 2zm0 6 .9 7h-1.8L12 8zm0 9.2a1.3 1.3 0 1 1 0 2.6 1.3 1.3 0 0 1 0-2.6z" fill="currentColor" />
        </svg>
        <span>
          The sensor has drifted by {qty(ep.offset_x, unit)}
          {ep.kind === "shape" ? ", and the curve itself changed" : ""}
        </span>
        <span className="drift-when">
          detected {when(ep.detected_at)} · {ago(ep.detected_at, now)}
        </span>
      </div>
      <p className="drift-message" data-testid="drift-message">
        {ep.message}
      </p>
      <div className="drift-facts">
        <Fact label="Size in task units" testid="drift-size-x" big>
          {qty(ep.offset_x, unit)}
        </Fact>
        <Fact label="Size in the signal" testid="drift-size-s" big>
          {sig(ep.offset_s)} {mapping.signal_unit}
        </Fact>
        <Fact label="Detected">
          {sourceText(ep)}
          <div className="muted small">
            monitor {num(ep.statistic)} σ, alarm above {DRIFT_THRESHOLD}
            {ep.alarms > 1 ? ` · ${ep.alarms} alarms` : ""}
          </div>
        </Fact>
        <Fact label="Began">
          {ep.since_tuple_id != null ? (
            <>
              with point #{ep.since_tuple_id}
              <div className="muted small">{when(ep.since_at)}</div>
            </>
          ) : (
            <span className="muted">at the check</span>
          )}
        </Fact>
        <Fact label="Policy">
          {policyInfo(ep.policy).short}
          <div className="muted small">{ep.kind === "offset" ? "an offset" : "a change of shape"}</div>
        </Fact>
      </div>
      <div className="drift-done">
        <div className="drift-fact-label">What ChangeCal did</div>
        <Actions actions={ep.actions} />
      </div>
      <div className="actions">
        <a className="btn small" href={affectedLink(mapping.id, ep)} data-nav="" data-testid="drift-affected-link">
          Show the learned points it affected
        </a>
        <a className="btn small" href={`#/mappings/${mapping.id}/history`} data-nav="">
          Drift history
        </a>
        {!asking && (
          <WriteButton className="btn small" onClick={() => setAsking(true)} data-testid="drift-dismiss" title="The warning needs nothing more: close it, with a reason">
            Dismiss…
          </WriteButton>
        )}
      </div>
      {asking && (
        <form
          className="drift-dismiss"
          data-testid="drift-dismiss-form"
          onSubmit={(e) => {
            e.preventDefault();
            void dismiss();
          }}
        >
          <label htmlFor="drift-reason" className="field-label">
            Why does this need nothing more?
          </label>
          <div className="row">
            <input
              id="drift-reason"
              value={reason}
              maxLength={2000}
              disabled={!can}
              data-write=""
              placeholder="e.g. the sensor was re-mounted and the reference recorded again"
              onChange={(e) => setReason(e.target.value)}
              data-testid="drift-reason"
            />
            <WriteButton type="submit" className="btn primary small" busy={busy} data-testid="drift-dismiss-confirm">
              Dismiss the warning
            </WriteButton>
            <button type="button" className="btn small" data-nav="" onClick={() => setAsking(false)}>
              Cancel
            </button>
          </div>
          <div className="muted small">The episode is kept in the drift history with your reason; the drift monitor starts afresh.</div>
          {error && <div className="field-error">{error}</div>}
        </form>
      )}
    </section>
  );
}

const STATUS: Record<string, { label: string; cls: string }> = {
  open: { label: "open", cls: "bad" },
  resolved: { label: "resolved", cls: "ok" },
  dismissed: { label: "dismissed", cls: "grey" },
};

/** Every drift episode of a mapping, newest first. */
export function DriftHistory({ mapping }: { mapping: Mapping }) {
  const episodes = useResource((signal) => api("list_drift_episodes", { path: { mapping_id: mapping.id }, signal }), [mapping.id]);
  useLiveRefresh(episodes.reload, (ev) => ev.mapping_id === mapping.id && ev.kind.startsWith("drift."));
  const list = episodes.data ?? [];
  const stat = mapping.drift_statistic;
  return (
    <section className="card" data-testid="drift-history" data-episodes={list.length}>
      <h2>
        Drift history <span className="count">{list.length}</span>
      </h2>
      <p className="muted">
        ChangeCal watches every learned point: when several in a row land on the same side of the estimate, the sensor has probably drifted.
        Policy: <b>{policyInfo(mapping.drift_policy).label}</b> (change it under Settings). The drift monitor stands at{" "}
        <b data-testid="drift-statistic">{num(stat)} σ</b>; it alarms above {DRIFT_THRESHOLD} σ.
      </p>
      <div className="drift-gauge" title={`${num(stat)} σ of ${DRIFT_THRESHOLD} σ`}>
        <div style={{ width: `${Math.min(100, (100 * stat) / DRIFT_THRESHOLD)}%` }} className={stat >= DRIFT_THRESHOLD * 0.66 ? "high" : ""} />
      </div>
      {episodes.error ? (
        <Notice kind="error">{messageOf(episodes.error)}</Notice>
      ) : !episodes.data ? (
        <p className="muted">Loading…</p>
      ) : list.length === 0 ? (
        <p className="muted">No drift detected so far.</p>
      ) : (
        <div className="table-scroll" tabIndex={0} role="region" aria-label="Drift episodes">
          <table className="table drift-table">
            <thead>
              <tr>
                <th>Detected</th>
                <th>Status</th>
                <th className="num">Size</th>
                <th>What was detected and done</th>
                <th>Ended</th>
              </tr>
            </thead>
            <tbody>
              {list.map((ep) => {
                const st = STATUS[ep.status] ?? { label: ep.status, cls: "grey" };
                return (
                  <tr key={ep.id} data-episode={ep.id} data-status={ep.status}>
                    <td className="nowrap">
                      {when(ep.detected_at)}
                      <div className="muted small">episode #{ep.id}</div>
                    </td>
                    <td>
                      <span className={`badge ${st.cls}`}>{st.label}</span>
                    </td>
                    <td className="num nowrap">
                      {qty(ep.offset_x, ep.unit)}
                      <div className="muted small">{sig(ep.offset_s)} signal</div>
                    </td>
                    <td>
                      {ep.message}{" "}
                      <a href={affectedLink(mapping.id, ep)} data-nav="">
                        Points affected →
                      </a>
                    </td>
                    <td className="nowrap">
                      {ep.resolved_at ? when(ep.resolved_at) : <span className="muted">still open</span>}
                    </td>
                  </tr>
                );
              })}
            </tbody>
          </table>
        </div>
      )}
    </section>
  );
}

// ------------------------------------------------------------------ events in plain words

export const DRIFT_EVENT_KINDS = ["drift.detected", "drift.escalated", "drift.resolved", "drift.dismissed", "reference.checked", "reference.recorded"];

const EVENT_BADGE: Record<string, { label: string; cls: string }> = {
  "drift.detected": { label: "drift detected", cls: "bad" },
  "drift.escalated": { label: "still drifting", cls: "bad" },
  "drift.resolved": { label: "drift resolved", cls: "ok" },
  "drift.dismissed": { label: "drift dismissed", cls: "grey" },
  "reference.checked": { label: "reference check", cls: "ok" },
  "reference.recorded": { label: "reference", cls: "grey" },
};

export function eventBadge(ev: ApiEvent): { label: string; cls: string } {
  if (ev.kind === "reference.checked" && ev.data.within_noise_band === false) return { label: "reference check", cls: "bad" };
  if (ev.kind === "reference.recorded" && ev.data.drift_episode_id != null) return { label: "re-referenced", cls: "meh" };
  return EVENT_BADGE[ev.kind] ?? { label: ev.kind, cls: "grey" };
}

const n = (v: unknown): number | null => (typeof v === "number" && Number.isFinite(v) ? v : null);
const s = (v: unknown): string => (typeof v === "string" ? v : "");

/** One drift or reference event as a sentence. */
export function eventText(ev: ApiEvent, m: Pick<Mapping, "unit" | "signal_unit">): string {
  const d = ev.data;
  const unit = s(d.unit) || m.unit;
  const size = `${qty(n(d.offset_x), unit)} (${sig(n(d.offset_s))} ${m.signal_unit})`;
  switch (ev.kind) {
    case "drift.detected": {
      const how =
        d.source === "reference_check"
          ? "by a reference check"
          : `from ${n(d.residuals) ?? "several"} learned points in a row${n(d.since_tuple_id) != null ? `, beginning with point #${d.since_tuple_id}` : ""}`;
      return `Drift detected ${how}: the sensor is off by ${size}; policy ${s(d.policy) || "–"}. ${sentence(s(d.message))}`;
    }
    case "drift.escalated":
      return `Still drifting (alarm ${n(d.alarms) ?? "?"}): another ${size}${d.kind_now === "shape" ? "; the curve itself changed" : ""}. ${sentence(s(d.message))}`;
    case "drift.resolved":
      return `Drift resolved: ${sentence(s(d.message))}`;
    case "drift.dismissed":
      return `Drift warning dismissed by ${ev.actor}${s(d.reason) ? `: “${s(d.reason)}”` : " (no reason given)"}.`;
    case "reference.checked": {
      const off = n(d.offset);
      return d.within_noise_band
        ? `Reference check: the sensor reads ${num(n(d.s_raw))} ${m.signal_unit} at the reference (s_ref ${num(n(d.s_ref))}, ${sig(off)}), inside the noise band: no drift.`
        : `Reference check: the sensor reads ${num(n(d.s_raw))} ${m.signal_unit} at the reference, ${sig(off)} from s_ref ${num(n(d.s_ref))}: outside the noise band, so it has drifted.`;
    }
    case "reference.recorded": {
      const prev = (d.previous ?? {}) as { s_ref?: unknown };
      if (d.drift_episode_id != null)
        return `Re-referenced because of drift episode #${d.drift_episode_id}: s_ref is now ${num(n(d.s_ref))}, at the same p_ref ${qty(n(d.position), m.unit, { sign: false })}.`;
      return `Reference recorded: p_ref ${qty(n(d.position), m.unit, { sign: false })}, s_ref ${num(n(d.s_ref))}${n(prev.s_ref) != null ? ` (was ${num(n(prev.s_ref))})` : ""}.`;
    }
    default:
      return ev.kind;
  }
}

/** A drift or reference event in the history's timeline. */
export function EventItem({ ev, mapping }: { ev: ApiEvent; mapping: Mapping }) {
  const b = eventBadge(ev);
  return (
    <li className={`tl-item ${b.cls} tl-event`} data-event={ev.kind} data-event-id={ev.id}>
      <div className="tl-head">
        <span className={`badge ${b.cls}`}>{b.label}</span>
        <span className="muted">
          {when(ev.at)} · {ev.actor}
        </span>
      </div>
      <div className="tl-text tl-event-text">{eventText(ev, mapping)}</div>
    </li>
  );
}
