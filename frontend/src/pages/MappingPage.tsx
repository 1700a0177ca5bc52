import { api, messageOf, type ApiEvent, type Mapping } from "../api/client";
import { DriftBanner } from "../components/Drift";
import { ConnectPanel } from "../components/ConnectPanel";
import { Sensors } from "../components/Sensors";
import { SettingsFile } from "../components/SettingsFile";
import { Verdict } from "../components/Verdict";
import { Loading, Notice, Tabs, WriteButton } from "../components/ui";
import { caseShort, caseText, coordinateLabel, num, qty, when } from "../format";
import { go, useLiveRefresh, useResource } from "../hooks";
import { DataTab } from "./DataTab";
import { FunctionTab } from "./FunctionTab";
import { HistoryTab } from "./HistoryTab";
import { MappingEditor } from "./MappingEditor";
import { ReferenceHistory, ReferenceStep } from "./ReferenceStep";

type Tab = "function" | "history" | "data" | "reference" | "settings";
const TABS: { key: Tab; label: string }[] = [
  { key: "function", label: "Change function" },
  { key: "history", label: "History & success" },
  { key: "data", label: "Import & export" },
  { key: "reference", label: "Reference" },
  { key: "settings", label: "Settings" },
];

export function MappingPage({ id, tab }: { id: number; tab: string | undefined }) {
  const active = (TABS.find((t) => t.key === tab)?.key ?? "function") as Tab;
  const mapping = useResource((signal) => api("get_mapping", { path: { mapping_id: id }, signal }), [id]);
  useLiveRefresh(mapping.reload, (ev: ApiEvent) => ev.mapping_id === id || ev.kind.startsWith("attempt."));

  if (mapping.error && !mapping.data) return <Notice kind="error" title="This mapping cannot be shown">{messageOf(mapping.error)}</Notice>;
  if (!mapping.data) return <Loading what="Loading the mapping" />;
  const m = mapping.data;
  const setTab = (t: Tab) => go(`mappings/${m.id}/${t}`);

  return (
    <div className="mapping-page" data-testid="mapping-page" data-mapping={m.id}>
      <header className="page-head">
        <div>
          <div className="crumbs">
            <a href="#/mappings" data-nav="">
              Mappings
            </a>{" "}
            /
          </div>
          <h1>
            {m.name} <span className={`chip ${m.motion_alters_signal ? "loop" : "est"}`}>{caseShort(m)}</span>
          </h1>
          <p className="facts">
            {coordinateLabel(m.coordinate)} in the <b>{m.task_frame}</b> frame · signal <code>{m.signal}</code> · noise band ±{num(m.noise_band)} {m.signal_unit} · correction{" "}
            {qty(m.range_lo, m.unit)} … {qty(m.range_hi, m.unit)}
          </p>
          <p className="muted">
            {m.description ? `${m.description.replace(/[.!?]?\s*$/, ".")} ` : ""}
            {caseText(m)}
          </p>
        </div>
        <div className="head-side">
          {m.reference ? (
            <div className="ref-box">
              <div className="muted small">Reference</div>
              <div>
                p_ref <b>{qty(m.reference.position, m.unit, { sign: false })}</b>
              </div>
              <div className="muted small">recorded {when(m.reference.recorded_at)}</div>
            </div>
          ) : (
            <div className="ref-box warn">No reference yet</div>
          )}
        </div>
      </header>

      <Verdict mapping={m} />
      <DriftBanner mapping={m} onChanged={mapping.reload} />
      {m.pending_steps > 0 && (
        <Notice kind="warn" title={`${m.pending_steps} step${m.pending_steps === 1 ? "" : "s"} wait${m.pending_steps === 1 ? "s" : ""} for a person`}>
          The robot is waiting. <a href="#/guidance">Answer under Guidance →</a>
        </Notice>
      )}
      {!m.reference && active !== "reference" && (
        <Notice kind="warn" title="First: record the reference">
          Before the robot can ask for corrections, ChangeCal needs to know what “no change” looks like.{" "}
          <a href={`#/mappings/${m.id}/reference`}>Record the reference →</a>
        </Notice>
      )}
      {m.deleted_at && <Notice kind="warn">This mapping was deleted on {when(m.deleted_at)}. Its history stays readable; nothing new is learned.</Notice>}
      <Sensors mapping={m} onChanged={mapping.reload} />
      <ConnectPanel mapping={m} />

      <Tabs tabs={TABS} active={active} onSelect={setTab} />
      <div className="tab-body">
        {active === "function" && <FunctionTab mapping={m} />}
        {active === "history" && <HistoryTab mapping={m} />}
        {active === "data" && <DataTab mapping={m} />}
        {active === "reference" && (
          <div className="grid-ref">
            <section className="card">
              <h2>{m.reference ? "Record the reference again" : "Record the reference"}</h2>
              {m.reference && (
                <p className="muted">
                  Do this again when the fixture, a stop or a sensor has moved: the current reference is p_ref ={" "}
                  {qty(m.reference.position, m.unit, { sign: false })} with readings{" "}
                  {Object.entries(m.reference.readings)
                    .map(([k, v]) => `${k} = ${num(v)}`)
                    .join(", ")}
                  .
                </p>
              )}
              <ReferenceStep mapping={m} onRecorded={() => mapping.reload()} />
            </section>
            <section className="card">
              <h2>References recorded</h2>
              <ReferenceHistory mapping={m} />
            </section>
            <Sensors mapping={m} show="hint" />
          </div>
        )}
        {active === "settings" && (
          <section className="card">
            <MappingEditor mapping={m} onSaved={() => mapping.reload()} />
            <SettingsFile mapping={m} onApplied={() => mapping.reload()} />
            <DeleteMapping m={m} />
          </section>
        )}
      </div>
    </div>
  );
}

function DeleteMapping({ m }: { m: Mapping }) {
  if (m.deleted_at) return null;
  return (
    <div className="danger-zone">
      <div>
        <b>Delete this mapping</b>
        <div className="muted small">It disappears from the list and learns nothing more; its history stays readable and its name becomes free.</div>
      </div>
      <WriteButton
        className="btn danger"
        onClick={async () => {
          if (!window.confirm(`Delete the mapping “${m.name}”? Its history stays readable.`)) return;
          try {
            await api("delete_mapping", { path: { mapping_id: m.id } });
            go("mappings");
          } catch (e) {
            window.alert(messageOf(e));
          }
        }}
      >
        Delete mapping
      </WriteButton>
    </div>
  );
}
