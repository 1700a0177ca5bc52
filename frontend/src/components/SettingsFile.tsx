// "Download settings" and "Upload settings…" for one mapping: the same YAML file as
// `changecal export --mapping NAME` (GET /mappings/{id}/settings). An upload is checked by the
// service first (POST /mappings-file, a dry run for this mapping: the difference, or every
// problem with its field) and applied with a click, only if the difference is still the one
// shown. The YAML is read and written by the service only: no YAML code in the browser.
import { useState } from "react";
import { api, ApiError, authHeaders, messageOf, url, type FieldError, type Mapping, type Schemas } from "../api/client";
import { FileButton, Notice, WriteButton } from "./ui";

type Result = Schemas["MappingFileResult"];
type Step = Schemas["MappingFileStep"];

const fileName = (name: string) => `${name.replace(/[^A-Za-z0-9._-]+/g, "-").replace(/^-+|-+$/g, "") || "mapping"}.yaml`;

function show(v: unknown): string {
  if (v === null || v === undefined) return "—";
  if (typeof v === "boolean") return v ? "yes" : "no";
  return typeof v === "string" ? v : JSON.stringify(v);
}

/** "mappings[0].noise_band" → "noise_band": the file holds this one mapping. */
const fieldOf = (path: string) => path.replace(/^mappings\[0\]\.?/, "") || path;

export function SettingsFile({ mapping, onApplied }: { mapping: Mapping; onApplied?: () => void }) {
  const [busy, setBusy] = useState(false);
  const [file, setFile] = useState<{ name: string; text: string } | null>(null);
  const [shown, setShown] = useState<Result | null>(null);
  const [problems, setProblems] = useState<FieldError[] | null>(null);
  const [error, setError] = useState<string | null>(null);
  const [applied, setApplied] = useState<Step | null>(null);

  const reset = () => {
    setShown(null);
    setProblems(null);
    setError(null);
    setApplied(null);
  };

  async function download() {
    setError(null);
    try {
      const res = await fetch(url("get_mapping_settings", { path: { mapping_id: mapping.id } }), {
        headers: { Accept: "application/yaml", ...authHeaders() },
      });
      if (!res.ok) throw new Error(`The settings could not be fetched (${res.status}).`);
      const text = await res.text();
      const a = document.createElement("a");
      a.href = URL.createObjectURL(new Blob([text], { type: "application/yaml" }));
      a.download = fileName(mapping.name);
      document.body.appendChild(a);
      a.click();
      a.remove();
      setTimeout(() => URL.revokeObjectURL(a.href), 10000);
    } catch (e) {
      setError(messageOf(e));
    }
  }

  async function check(name: string, text: string) {
    reset();
    setFile({ name, text });
    setBusy(true);
    try {
      setShown(await api("apply_mappings_file", { body: { file: text, mapping_id: mapping.id, dry_run: true } }));
    } catch (e) {
      if (e instanceof ApiError && e.status === 422 && e.errors.length) setProblems(e.errors);
      else setError(messageOf(e));
    } finally {
      setBusy(false);
    }
  }

  async function apply() {
    if (!file || !shown) return;
    setBusy(true);
    setError(null);
    try {
      const done = await api("apply_mappings_file", {
        body: { file: file.text, mapping_id: mapping.id, dry_run: false, plan: shown.plan },
      });
      setShown(null);
      setApplied(done.steps[0] ?? null);
      onApplied?.();
    } catch (e) {
      setError(messageOf(e));
    } finally {
      setBusy(false);
    }
  }

  const step = shown?.steps[0];
  return (
    <section className="settings-file" data-testid="settings-file" style={{ borderTop: "1px solid var(--line)", marginTop: 20, paddingTop: 14 }}>
      <h2>Settings as a file</h2>
      <p className="muted">
        The settings of this mapping as YAML, the same file as <code>changecal export --mapping "{mapping.name}"</code>: keep it with the cell's set-up, edit
        it, and upload it here or apply it with <code>changecal apply</code>. Learned points and the reference are not in it.
      </p>
      <div className="row wrap">
        <button type="button" className="btn" data-nav="" data-testid="settings-download" onClick={() => void download()}>
          Download settings
        </button>
        <FileButton accept=".yaml,.yml,application/yaml,text/yaml,text/plain" testid="settings-upload" onFile={check}>
          Upload settings…
        </FileButton>
        {file && <span className="muted">File: {file.name}</span>}
      </div>

      {busy && !shown && <p className="muted">Checking the file…</p>}
      {error && (
        <Notice kind="error" title="Not applied">
          {error}
        </Notice>
      )}
      {problems && (
        <div data-testid="settings-problems">
          <Notice kind="error" title={`The file has ${problems.length} problem${problems.length === 1 ? "" : "s"}; nothing was changed`}>
            <ul>
              {problems.map((p, i) => (
                <li key={i} data-field={fieldOf(p.field)}>
                  <code>{fieldOf(p.field)}</code>: {p.message}
                </li>
              ))}
            </ul>
          </Notice>
        </div>
      )}
      {step && step.action === "unchanged" && (
        <div data-testid="settings-unchanged">
          <Notice kind="ok">Nothing to change: the file's settings are this mapping's.</Notice>
        </div>
      )}
      {step && step.action !== "unchanged" && (
        <div data-testid="settings-diff">
          <p>
            Uploading <b>{file?.name}</b> changes {step.changes.length} setting{step.changes.length === 1 ? "" : "s"} of this mapping:
          </p>
          <div className="table-scroll" tabIndex={0} role="region" aria-label="Settings that change">
            <table className="table compact">
              <thead>
                <tr>
                  <th scope="col">Setting</th>
                  <th scope="col">Now</th>
                  <th scope="col">In the file</th>
                </tr>
              </thead>
              <tbody>
                {step.changes.map((c) => (
                  <tr key={c.field} data-field={c.field}>
                    <td>
                      <code>{c.field}</code>
                    </td>
                    <td>{c.before === null && c.field === "tolerance" ? "derived" : show(c.before)}</td>
                    <td>
                      <b>{show(c.after)}</b>
                    </td>
                  </tr>
                ))}
              </tbody>
            </table>
          </div>
          {step.notes?.map((n, i) => (
            <p key={i} className="muted small">
              {n}
            </p>
          ))}
          <div className="row wrap">
            <WriteButton className="btn primary" busy={busy} data-testid="settings-apply" onClick={() => void apply()}>
              Apply {step.changes.length === 1 ? "this change" : `these ${step.changes.length} changes`}
            </WriteButton>
            <button type="button" className="btn" data-nav="" onClick={reset} disabled={busy}>
              Cancel
            </button>
          </div>
        </div>
      )}
      {applied && (
        <div data-testid="settings-applied">
          <Notice kind="ok">Applied: {applied.changes.map((c) => c.field).join(", ")}.</Notice>
        </div>
      )}
    </section>
  );
}
