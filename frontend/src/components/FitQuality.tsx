import { api, type ChangeFunction, type Mapping } from "../api/client";
import { estimatorInfo, NOISE_SOURCES, num, qty, unitSymbol, when } from "../format";
import { useLiveRefresh, useResource } from "../hooks";

/** The estimator in one line, for the stats row. */
export function estimatorStat(mapping: Mapping, fn: ChangeFunction): { value: string; sub: string } {
  const used = estimatorInfo(fn.kind).short;
  return {
    value: used.charAt(0).toUpperCase() + used.slice(1),
    sub:
      fn.cv_error != null
        ? `cross-validated ${pm(fn.cv_error, mapping.unit)} · tolerance ${pm(mapping.tolerance, mapping.unit)}`
        : `${fn.estimator === "auto" ? "chosen from the data" : "set"} · tolerance ${pm(mapping.tolerance, mapping.unit)}`,
  };
}

/** "±2.1 mm" */
function pm(v: number, unit: string): string {
  return `±${qty(v, unit, { sign: false })}`;
}

/** How the error compares with the tolerance, in a few words. */
function verdict(cv: number, tolerance: number): { text: string; cls: string } {
  if (cv <= tolerance / 2) return { text: "well inside the tolerance", cls: "good-text" };
  if (cv <= tolerance) return { text: "inside the tolerance, not by much", cls: "" };
  return { text: "larger than the tolerance: more points (or more readings) are needed", cls: "bad-text" };
}

/**
 * Which estimator the function uses and how well it predicts points it has not seen (the
 * cross-validated error against the tolerance), every candidate's error, the measured noise of
 * one reading, and the readings advice of the last estimate.
 */
export function FitQuality({ mapping, fn }: { mapping: Mapping; fn: ChangeFunction }) {
  const unit = mapping.unit;
  const id = mapping.id;
  const used = estimatorInfo(fn.kind);
  const setting = estimatorInfo(fn.estimator);
  const auto = fn.estimator === "auto";
  const candidates = Object.entries(fn.candidates ?? {}).sort((a, b) => a[1] - b[1]);
  const worst = candidates.length ? Math.max(mapping.tolerance, ...candidates.map(([, e]) => e)) : mapping.tolerance;

  // The readings advice comes with every estimate; attempts keep it (read-only estimates are
  // not stored, and corrective loops carry none).
  const last = useResource(
    (signal) =>
      mapping.motion_alters_signal
        ? Promise.resolve(null)
        : api("list_attempts", { path: { mapping_id: id }, query: { limit: 1 }, signal }).then((a) => a[0] ?? null),
    [id, mapping.motion_alters_signal],
  );
  useLiveRefresh(last.reload, (ev) => ev.mapping_id === id && ev.kind.startsWith("attempt."));
  const a = last.data;

  return (
    <section className="card fit-quality" data-testid="fit-quality" data-kind={fn.kind} data-estimator={fn.estimator}>
      <h2>How well the function is known</h2>
      <p className="fit-line" data-testid="fit-summary">
        <b>{used.short[0].toUpperCase() + used.short.slice(1)}</b>
        {fn.cv_error != null ? (
          <>
            , cross-validated error <b data-testid="cv-error">{pm(fn.cv_error, unit)}</b> (tolerance{" "}
            <span data-testid="fit-tolerance">{pm(mapping.tolerance, unit)}</span>
            {mapping.tolerance_source === "derived" ? ", derived" : ""}):{" "}
            <span className={verdict(fn.cv_error, mapping.tolerance).cls}>{verdict(fn.cv_error, mapping.tolerance).text}</span>.
          </>
        ) : (
          <>
            {" "}
            (tolerance <span data-testid="fit-tolerance">{pm(mapping.tolerance, unit)}</span>
            {mapping.tolerance_source === "derived" ? ", derived" : ""}).
          </>
        )}
      </p>
      <p className="muted small" data-testid="fit-why">
        {auto ? (
          fn.initial ? (
            <>Nothing learned yet: the first guess is a straight line. Once points are learned, the candidates are compared by cross-validated error.</>
          ) : fn.cv_error == null ? (
            <>Too few learned points to cross-validate yet.</>
          ) : (
            <>
              Chosen from the data: of the candidates, it predicted best the learned points it was not fitted to. The error is the root mean square
              of those out-of-sample misses, in {unitSymbol(unit) === "°" ? "degrees" : unit}.
            </>
          )
        ) : fn.kind !== fn.estimator ? (
          <>
            The setting is {setting.short}; it did not fit these points (too few, or its direction contradicts them), so {used.short} is used.
            Only “chosen from the data” measures a cross-validated error.
          </>
        ) : (
          <>Set to {setting.short} in the settings. Only “chosen from the data” measures a cross-validated error and compares the candidates.</>
        )}
      </p>
      {candidates.length > 0 && (
        <table className="table compact candidates" data-testid="fit-candidates">
          <thead>
            <tr>
              <th>Candidate</th>
              <th className="num">Cross-validated error</th>
              <th className="wide-col">against the tolerance (line)</th>
            </tr>
          </thead>
          <tbody>
            {candidates.map(([kind, e]) => (
              <tr key={kind} data-candidate={kind} className={kind === fn.kind ? "chosen" : undefined}>
                <td className="nowrap">
                  {estimatorInfo(kind).short}
                  {kind === fn.kind && <span className="tag">used</span>}
                </td>
                <td className="num">{pm(e, unit)}</td>
                <td>
                  <div className="cv-bar" title={`${pm(e, unit)} of ${pm(mapping.tolerance, unit)}`}>
                    <div className={`cv-fill${e > mapping.tolerance ? " over" : ""}`} style={{ width: `${(100 * e) / worst}%` }} />
                    <div className="cv-tol" style={{ left: `${(100 * mapping.tolerance) / worst}%` }} />
                  </div>
                </td>
              </tr>
            ))}
          </tbody>
        </table>
      )}
      <div className="fit-facts">
        <div data-testid="noise-sigma" data-source={mapping.noise_sigma_source}>
          <span className="muted">Noise of one reading:</span> σ = <b>{num(mapping.noise_sigma)}</b> {mapping.signal_unit},{" "}
          {NOISE_SOURCES[mapping.noise_sigma_source] ?? mapping.noise_sigma_source}.
        </div>
        {a && (
          <div data-testid="readings-advice" data-advised={a.readings_advised} data-used={a.readings_used}>
            <span className="muted">Readings:</span>{" "}
            {a.advice ? (
              <>
                <span className="warn-text" data-testid="advice-text">
                  {a.advice}
                </span>{" "}
                <span className="muted">
                  (the last estimate, attempt #{a.number} at {when(a.created_at)}, combined {a.readings_used} reading{a.readings_used === 1 ? "" : "s"} per
                  channel; {a.readings_advised} are advised)
                </span>
              </>
            ) : (
              <>
                the last estimate (attempt #{a.number}) combined {a.readings_used} reading{a.readings_used === 1 ? "" : "s"} per channel: enough for the
                tolerance.
              </>
            )}
          </div>
        )}
      </div>
    </section>
  );
}
