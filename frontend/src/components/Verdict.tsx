import { api, type Mapping, type Schemas } from "../api/client";
import { useState } from "react";
import { useLiveRefresh, useResource } from "../hooks";

export type VerdictData = Schemas["VerdictPublic"];

/** "Ready" / "Not ready yet", for the mappings list. */
export function VerdictChip({ verdict }: { verdict: VerdictData | null | undefined }) {
  if (!verdict) return <span className="muted">–</span>;
  return (
    <span className={`tag ${verdict.ready ? "ok" : "warn"}`} title={verdict.headline} data-testid="verdict-chip" data-ready={String(verdict.ready)}>
      {verdict.ready ? "Ready" : "Not ready yet"}
    </span>
  );
}

/**
 * Is the mapping good enough for its task? The service's verdict (GET /mappings/{id}/stats):
 * the last 20 executions within the tolerance, the expected error against it, and what to do
 * when it is not ready.
 */
export function Verdict({ mapping }: { mapping: Mapping }) {
  const id = mapping.id;
  const stats = useResource((signal) => api("get_stats", { path: { mapping_id: id }, signal }), [id, mapping.revision]);
  useLiveRefresh(stats.reload, (ev) => ev.mapping_id === id && /^(attempt|loop|tuple|drift|reference|mapping)\./.test(ev.kind), 300);
  // the advice folds away until there is something to judge (before the first execution it
  // says "run executions", and the reference step or the connect panel come first); the
  // person's own choice holds after that
  const [open, setOpen] = useState<boolean | null>(null);
  const v = stats.data?.verdict;
  if (!v || !stats.data) return null;
  const isOpen = open ?? (stats.data.executions > 0 && mapping.reference != null);
  const [state, ...rest] = v.headline.split(": ");
  return (
    <section className={`verdict ${v.ready ? "ready" : "not-ready"}`} data-testid="verdict" data-ready={String(v.ready)} aria-live="polite">
      <div className="verdict-head">
        <span className="verdict-mark" aria-hidden="true">
          {v.ready ? "✓" : "!"}
        </span>
        <div className="verdict-text">
          <div className="verdict-title" data-testid="verdict-headline">
            <b>{state}:</b> {rest.join(": ")}
          </div>
          <details className="verdict-advice" open={isOpen} onToggle={(e) => setOpen((e.currentTarget as HTMLDetailsElement).open)} data-testid="verdict-details">
            <summary>
              {v.advice.length > 0 ? (v.ready ? `Still worth doing (${v.advice.length})` : `What to do (${v.advice.length})`) : "How this is judged"}
            </summary>
            <div className="muted small">
              Is it good enough? Within the tolerance means {v.within_means}. Ready takes {v.needed} of the last {v.window} and an expected error no
              larger than the tolerance.
            </div>
            {v.advice.length > 0 && (
              <ul data-testid="verdict-advice">
                {v.advice.map((a) => (
                  <li key={a.code} data-code={a.code}>
                    {a.message}
                  </li>
                ))}
              </ul>
            )}
          </details>
        </div>
      </div>
    </section>
  );
}
