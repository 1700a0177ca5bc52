import { useMemo, useState } from "react";
import { api, messageOf, type ApiEvent, type ChangeFunction, type Mapping, type Tuple } from "../api/client";
import { affectedBy, DRIFT_THRESHOLD, driftSize, policyInfo } from "../components/Drift";
import { estimatorStat, FitQuality } from "../components/FitQuality";
import { BEFORE_COLOUR, censored, ChangeFunctionPlot, curveAt, InversePlot, provenance, type PlotTuple } from "../components/FunctionPlots";
import { Explain, Loading, Notice, Stat, WriteButton, useShowMore } from "../components/ui";
import { median, num, qty, sig, SOURCES, sourceInfo, uncertaintyText, unitSymbol, when } from "../format";
import { go, useHashQuery, useLiveRefresh, useNow, useResource } from "../hooks";

export function expectedError(fn: ChangeFunction | undefined): number | null {
  return fn ? median(fn.expected_error.x) : null;
}

/** Which tuples were active at `at`, from the discard/restore events. */
function activeAt(tuples: Tuple[], statusEvents: ApiEvent[], at: number): Map<number, boolean> {
  const state = new Map<number, boolean>();
  for (const t of tuples) if (new Date(t.created_at).getTime() <= at) state.set(t.id, true);
  for (const e of statusEvents) {
    if (new Date(e.at).getTime() > at || e.subject_id == null || !state.has(e.subject_id)) continue;
    state.set(e.subject_id, e.kind === "tuple.restored");
  }
  return state;
}

const byMapping = (id: number) => (ev: ApiEvent) => ev.mapping_id === id;
const STEPS = 1000; // positions of the time slider; the last one is "now, live"

export function FunctionTab({ mapping }: { mapping: Mapping }) {
  const id = mapping.id;
  const now = useNow(5000);
  const [at, setAt] = useState<number | null>(null); // null: now, live
  const [highlight, setHighlight] = useState<number | null>(null);
  const [showDiscarded, setShowDiscarded] = useState(true);
  const [actionError, setActionError] = useState<string | null>(null);
  const [changed, setChanged] = useState<string | null>(null);
  const [busyId, setBusyId] = useState<number | null>(null);
  const iso = at === null ? undefined : new Date(at).toISOString();
  const query = useHashQuery();
  const driftFilter = Number(query.get("drift")) || null;

  const fn = useResource((signal) => api("get_change_function", { path: { mapping_id: id }, query: { points: 240, at: iso }, signal }), [id, iso]);
  const tuples = useResource((signal) => api("list_tuples", { path: { mapping_id: id }, query: { limit: 100000 }, signal }), [id]);
  const statusEvents = useResource(
    async (signal) => {
      if (at === null) return [] as ApiEvent[];
      const [d, r] = await Promise.all([
        api("list_mapping_events", { path: { mapping_id: id }, query: { kind: "tuple.discarded", limit: 10000 }, signal }),
        api("list_mapping_events", { path: { mapping_id: id }, query: { kind: "tuple.restored", limit: 10000 }, signal }),
      ]);
      return [...d, ...r].sort((a, b) => a.id - b.id);
    },
    [id, at === null],
  );
  useLiveRefresh(() => {
    tuples.reload();
    if (at === null) fn.reload();
    else statusEvents.reload();
  }, byMapping(id));

  // Drift: the open episode, else the most recent one, and the function as it stood just before
  // the drift began (the monitor's change point, since_at; else just before it was detected:
  // at detected_at itself the re-referencing is already in), drawn as a dashed curve.
  const episodes = useResource((signal) => api("list_drift_episodes", { path: { mapping_id: id }, signal }), [id, mapping.drift?.id ?? null]);
  useLiveRefresh(episodes.reload, (ev) => ev.mapping_id === id && ev.kind.startsWith("drift."));
  const episode = mapping.drift ?? episodes.data?.[0] ?? null;
  const filterEpisode = driftFilter == null ? null : (episodes.data?.find((e) => e.id === driftFilter) ?? null);
  const beforeAt = episode ? new Date(new Date(episode.since_at ?? episode.detected_at).getTime() - 1).toISOString() : null;
  const before = useResource(
    (signal) =>
      beforeAt && at === null
        ? api("get_change_function", { path: { mapping_id: id }, query: { points: 240, at: beforeAt }, signal })
        : Promise.resolve(null),
    [id, beforeAt, at === null],
  );
  const beforeFn = at === null ? (before.data ?? null) : null;

  const plotTuples = useMemo<PlotTuple[]>(() => {
    const list = tuples.data ?? [];
    const atMs = at ?? Infinity;
    const status = at === null ? null : activeAt(list, statusEvents.data ?? [], atMs);
    const shown = list.filter((t) => at === null || new Date(t.created_at).getTime() <= atMs);
    const n = shown.length;
    return shown
      .map((t, i) => ({ ...t, shownActive: status ? (status.get(t.id) ?? false) : t.active, age: n > 1 ? i / (n - 1) : 1 }))
      .filter((t) => showDiscarded || t.shownActive);
  }, [tuples.data, statusEvents.data, at, showDiscarded]);

  const keep = (t: Tuple) => !filterEpisode || affectedBy(t, filterEpisode);
  const active = plotTuples.filter((t) => t.shownActive);
  const discarded = plotTuples.filter((t) => !t.shownActive);
  const allDiscarded = (tuples.data ?? []).filter((t) => !t.active);
  const gap = useMemo(() => {
    if (!beforeFn || !fn.data) return null;
    const f = fn.data;
    const old = curveAt(beforeFn, f.curve.x);
    // where points were learned (beyond them both curves only extrapolate), within the range
    let lo = Infinity;
    let hi = -Infinity;
    for (const t of active) {
      if (t.x < lo) lo = t.x;
      if (t.x > hi) hi = t.x;
    }
    if (!(lo < hi)) [lo, hi] = [f.range_lo, f.range_hi];
    lo = Math.max(lo, f.range_lo);
    hi = Math.min(hi, f.range_hi);
    let best: { x: number; d: number } | null = null;
    f.curve.x.forEach((x, i) => {
      const b = old[i];
      if (b == null || x < lo || x > hi) return;
      const d = f.curve.s[i] - b;
      if (!best || Math.abs(d) > Math.abs(best.d)) best = { x, d };
    });
    return best as { x: number; d: number } | null;
  }, [beforeFn, fn.data, active]);
  const unit = mapping.unit;
  const err = expectedError(fn.data);
  // the first whole millisecond after the mapping existed (created_at has microseconds)
  const start = new Date(mapping.created_at).getTime() + 1;
  const end = Math.max(now, start + 1000);
  const ticks = useMemo(() => {
    const list = tuples.data ?? [];
    const step = Math.max(1, Math.ceil(list.length / 150));
    return list.filter((_, i) => i % step === 0).map((t) => new Date(t.created_at).getTime());
  }, [tuples.data]);

  async function toggle(t: Tuple) {
    setBusyId(t.id);
    setActionError(null);
    try {
      if (t.active) await api("discard_tuple", { path: { tuple_id: t.id }, body: { reason: "" } });
      else await api("restore_tuple", { path: { tuple_id: t.id }, body: { reason: "" } });
      setChanged(
        `${t.active ? "Discarded" : "Restored"} tuple #${t.id} (x = ${qty(t.x, unit)}, s = ${sig(t.s)}). The estimate is now fitted ${t.active ? "without" : "with"} it.`,
      );
      tuples.reload();
      if (at === null) fn.reload();
    } catch (e) {
      setActionError(messageOf(e));
    } finally {
      setBusyId(null);
    }
  }

  if (!fn.data && fn.error) return <Notice kind="error">{messageOf(fn.error)}</Notice>;
  if (!fn.data || !tuples.data) return <Loading what="Loading the change function" />;
  const f = fn.data;

  return (
    <div
      className="function-tab"
      data-testid="function-tab"
      data-active={active.length}
      data-discarded={allDiscarded.length}
      data-tuples-used={f.tuples_used}
      data-live={at === null ? "yes" : "no"}
    >
      <div className="stats-row">
        <Stat
          label="Learned points in use"
          value={<span data-testid="active-count">{active.length}</span>}
          sub={discarded.length ? `${discarded.length} discarded (not used)` : f.initial ? "none yet: a straight first guess" : "none discarded"}
        />
        <Stat
          label="Expected error"
          value={err == null ? "–" : `±${qty(err, unit, { sign: false })}`}
          sub="median over the signal range"
          testid="expected-error"
        />
        <Stat label="Estimator" value={estimatorStat(mapping, f).value} sub={estimatorStat(mapping, f).sub} testid="estimator-stat" />
        <Stat
          label="Noise band"
          value={<span className={f.warning ? "warn-text" : ""}>±{num(f.noise_band)} {mapping.signal_unit}</span>}
          sub={
            f.noise_band_share != null
              ? `no change inside · ${Math.round(Math.min(f.noise_band_share, 1) * 100)} % of the signal's span`
              : "no change inside"
          }
          testid="noise-band-stat"
        />
        <Stat
          label="Drift monitor"
          value={<span className={mapping.drift ? "bad-text" : ""}>{mapping.drift ? "drift!" : `${num(mapping.drift_statistic)} σ`}</span>}
          sub={mapping.drift ? `open since ${when(mapping.drift.detected_at)}` : `alarms above ${DRIFT_THRESHOLD} σ · policy ${policyInfo(mapping.drift_policy).short}`}
          testid="drift-monitor"
        />
        <Stat
          label="Allowed correction"
          value={`${qty(f.range_lo, unit)} … ${qty(f.range_hi, unit)}`}
          sub={
            f.initial
              ? `direction not learned yet (the first guess assumes the signal ${f.increasing ? "rises" : "falls"})`
              : f.increasing
                ? "signal rises as the part moves +"
                : "signal falls as the part moves +"
          }
          testid="allowed-correction"
        />
      </div>

      {f.warning && (
        <Notice kind="warn" title="The noise band covers much of the signal">
          <span data-testid="band-warning">{f.warning}</span>
        </Notice>
      )}

      <div className={`time-travel${at !== null ? " past" : ""}`}>
        <label htmlFor="at-slider">
          {at === null ? (
            <>
              <span className="live-dot" /> Now — updates live as the cell learns
            </>
          ) : (
            <span>
              As it stood at <b data-testid="at-label">{when(new Date(at).toISOString())}</b>: {f.tuples_used} learned point{f.tuples_used === 1 ? "" : "s"} in
              use then
            </span>
          )}
        </label>
        <input
          id="at-slider"
          type="range"
          data-nav=""
          data-testid="time-slider"
          min={0}
          max={STEPS}
          step={1}
          list="tuple-times"
          aria-label="Moment shown"
          aria-valuetext={at === null ? "now" : `${when(new Date(at).toISOString())}, ${f.tuples_used} learned point${f.tuples_used === 1 ? "" : "s"} in use`}
          value={at === null ? STEPS : Math.round(((at - start) / (end - start)) * STEPS)}
          onChange={(e) => {
            const pos = Number(e.target.value);
            setAt(pos >= STEPS ? null : Math.round(start + (pos / STEPS) * (end - start)));
          }}
        />
        <datalist id="tuple-times">
          {ticks.map((t, i) => (
            <option key={i} value={Math.round(((t - start) / (end - start)) * STEPS)} />
          ))}
        </datalist>
        <div className="time-ends">
          <span>{when(mapping.created_at)} (created)</span>
          {at !== null ? (
            <button className="btn small" data-nav="" onClick={() => setAt(null)}>
              Back to now
            </button>
          ) : (
            <span className="muted">Drag to see the function at any moment; each tick is a learned point.</span>
          )}
          <span>now</span>
        </div>
      </div>

      <div className="plots">
        <section className="card">
          <h2>What the sensor shows for a displacement</h2>
          <ChangeFunctionPlot fn={f} tuples={plotTuples} highlight={highlight} before={beforeFn} signalUnit={mapping.signal_unit} />
          <div className="legend">
            <span>
              <span className="line" /> estimate{beforeFn ? " now" : ""}
            </span>
            {beforeFn && episode && (
              <span data-testid="before-legend" title={episode.message}>
                <span className="line dashed" style={{ borderColor: BEFORE_COLOUR }} /> before the drift (as at {when(beforeFn.at)}
                {episode.since_tuple_id != null ? `, before point #${episode.since_tuple_id}` : ""})
              </span>
            )}
            {SOURCES.map((s) => (
              <span key={s.key} title={s.help}>
                <span className="dot" style={{ background: s.colour }} /> {s.label}
              </span>
            ))}
            <span data-testid="legend-exact" title="search, guidance, corrective loop, seed or a measured offset: x is where the part was">
              <span className="dot" style={{ background: "#555" }} /> exact x
            </span>
            <span data-testid="legend-uncertain" title="the part was somewhere within x ± its uncertainty (a right guess: ± the tolerance it was confirmed in)">
              <span className="ubar">
                <i />
                <i />
              </span>{" "}
              x ± uncertainty{active.some(censored) ? ` (right first time: ±${qty(active.find(censored)!.x_uncertainty, unit, { sign: false })})` : ""}
            </span>
            <span>
              <span className="cross">×</span> discarded
            </span>
            <span>
              <span className="diamond" /> reference
            </span>
            <span>
              <span className="swatch noise" /> noise band
            </span>
            <span>
              <span className="swatch outside" /> outside the range
            </span>
            <span className="muted">paler = older</span>
            <label className="check small">
              <input type="checkbox" data-nav="" checked={showDiscarded} onChange={(e) => setShowDiscarded(e.target.checked)} /> show discarded
            </label>
          </div>
          {beforeFn && episode && (
            <p className="drift-compare small" data-testid="drift-compare">
              <b style={{ color: BEFORE_COLOUR }}>Drift {episode.status === "open" ? "detected" : episode.status}</b> {when(episode.detected_at)}: the
              sensor was off by {driftSize(episode, mapping.signal_unit)}.{" "}
              {gap ? (
                <>
                  Where points were learned, the curves now and before differ by up to {sig(gap.d)} (at x = {qty(gap.x, unit)}); the noise
                  band is ±{num(f.noise_band)} {mapping.signal_unit}.{" "}
                  {Math.abs(gap.d) > 2 * f.noise_band
                    ? "The curve itself has changed, not only its offset."
                    : episode.actions.some((a) => a.action === "re_referenced")
                      ? "The curve is about the same: the new reference took up the shift."
                      : "The curve itself has hardly changed."}
                </>
              ) : null}
            </p>
          )}
        </section>
        <section className="card">
          <h2>What the robot is told for a signal</h2>
          <InversePlot fn={f} signalUnit={mapping.signal_unit} />
          <div className="legend">
            <span>
              <span className="line" /> correction
            </span>
            <span>
              <span className="swatch band" /> ± expected error
            </span>
            <span>
              <span className="swatch noise" /> noise band: no move
            </span>
            <span>
              <span className="swatch outside" /> beyond the range: cut to it
            </span>
          </div>
        </section>
      </div>
      <Explain summary="How to read these two plots">
        <p>
          Each dot is one point ChangeCal has learned: the part was displaced by x ({unitSymbol(unit)}) from the reference when the signal had
          changed by s ({mapping.signal_unit}). Colours say how it was learned; older points are paler. A filled dot is exact (a search, a person, a loop, a seed);
          a ring on a horizontal bar is a right guess: the part was somewhere within ± the tolerance of the estimate, and ChangeCal learns it
          as that interval, not as the estimate itself. The blue line is the current estimate through them (and through
          the reference, the black diamond). The robot uses the right-hand plot: a signal in, a correction out, with the error to expect shaded.
          Inside the blue band the signal has not changed enough to count, and the robot does not move.
        </p>
      </Explain>

      <FitQuality mapping={mapping} fn={f} />

      {changed && (
        <Notice kind="ok">
          <span data-testid="tuple-changed">{changed}</span>
        </Notice>
      )}
      {actionError && <Notice kind="error">{actionError}</Notice>}
      {driftFilter != null && (
        <Notice kind="warn" title={`The learned points affected by drift episode #${driftFilter}`}>
          <span data-testid="drift-filter">
            {filterEpisode
              ? `${filterEpisode.since_tuple_id != null ? `Learned since the drift began (point #${filterEpisode.since_tuple_id}, ${when(filterEpisode.since_at)})` : "Learned since the reference check"}, or retired and re-learned because of it: ${(tuples.data ?? []).filter(keep).length} point(s). `
              : episodes.data
                ? "No such drift episode on this mapping. "
                : "Loading… "}
          </span>
          <button className="btn small" data-nav="" onClick={() => go(`mappings/${id}/function`)}>
            Show all points
          </button>
        </Notice>
      )}
      <TupleTable
        title={at === null ? "Learned points" : "Learned points at that moment"}
        tuples={[...active].filter(keep).reverse()}
        unit={unit}
        signalUnit={mapping.signal_unit}
        onHover={setHighlight}
        onToggle={toggle}
        busyId={busyId}
        testid="tuples-active"
        empty="Nothing learned yet. The first attempts, searches or corrective loops will add points here."
      />
      {(at === null ? allDiscarded : discarded).filter(keep).length > 0 && (
        <TupleTable
          title="Discarded (kept, not used by the estimate)"
          tuples={[...(at === null ? allDiscarded.map((t) => ({ ...t, shownActive: false, age: 1 })) : discarded)].filter(keep).reverse()}
          unit={unit}
          signalUnit={mapping.signal_unit}
          onHover={setHighlight}
          onToggle={toggle}
          busyId={busyId}
          testid="tuples-discarded"
        />
      )}
    </div>
  );
}

function TupleTable({
  title,
  tuples,
  unit,
  signalUnit,
  onHover,
  onToggle,
  busyId,
  testid,
  empty,
}: {
  title: string;
  tuples: PlotTuple[];
  unit: string;
  signalUnit: string;
  onHover: (id: number | null) => void;
  onToggle: (t: Tuple) => void;
  busyId: number | null;
  testid: string;
  empty?: string;
}) {
  const [limit, more] = useShowMore(50);
  return (
    <section className="card" data-testid={testid}>
      <h2>
        {title} <span className="count">{tuples.length}</span>
      </h2>
      {tuples.length === 0 ? (
        <p className="muted">{empty}</p>
      ) : (
        <div className="table-scroll scroll-box" tabIndex={0} role="region" aria-label="Tuples">
          <table className="table sticky">
            <thead>
              <tr>
                <th>#</th>
                <th>Learned</th>
                <th>How</th>
                <th className="num">Displacement x</th>
                <th className="num" title="0: x is exact; otherwise the part was within x ± this">Uncertainty</th>
                <th className="num">Signal change s ({signalUnit})</th>
                <th>From</th>
                <th>By</th>
                <th><span className="sr-only">Use</span></th>
              </tr>
            </thead>
            <tbody>
              {tuples.slice(0, limit).map((t) => {
                const src = sourceInfo(t.source);
                return (
                  <tr key={t.id} data-tuple={t.id} onMouseEnter={() => onHover(t.id)} onMouseLeave={() => onHover(null)}>
                    <td>{t.id}</td>
                    <td className="nowrap">{when(t.created_at)}</td>
                    <td className="nowrap">
                      <span className="dot" style={{ background: src.colour }} /> {src.label}
                    </td>
                    <td className="num">{qty(t.x, unit)}</td>
                    <td className="num nowrap" data-col="uncertainty">
                      {uncertaintyText(t.x_uncertainty, unit)}
                    </td>
                    <td className="num">{sig(t.s)}</td>
                    <td>
                      {provenance(t)}
                      {t.note && t.source !== "seed" && <div className="muted small">{t.note}</div>}
                      {!t.active && t.discard_reason && <div className="muted small">Discarded: {t.discard_reason}</div>}
                    </td>
                    <td>{t.actor}</td>
                    <td className="right">
                      {t.active ? (
                        <WriteButton className="btn small" busy={busyId === t.id} onClick={() => onToggle(t)} title="Stop using this point (it is kept)">
                          Discard
                        </WriteButton>
                      ) : (
                        <WriteButton className="btn small" busy={busyId === t.id} onClick={() => onToggle(t)} title="Use this point again">
                          Restore
                        </WriteButton>
                      )}
                    </td>
                  </tr>
                );
              })}
            </tbody>
          </table>
        </div>
      )}
      {more(tuples.length)}
    </section>
  );
}
