import { useId, useState, type ButtonHTMLAttributes, type ReactNode } from "react";
import type { Role } from "../api/client";
import { roleNeeded, useCan } from "../hooks";

/** A button that picks a text file to change something with, like `WriteButton` disabled
 *  (with the reason) when the role may not; `onFile` gets the file's name and text. */
export function FileButton({ role = "operator", accept, testid, onFile, children }: {
  role?: Role;
  accept: string;
  testid: string;
  onFile: (name: string, text: string) => void | Promise<void>;
  children: ReactNode;
}) {
  const can = useCan(role);
  return (
    <label className={`btn${can ? "" : " disabled"}`} title={can ? undefined : roleNeeded(role)}>
      {children}
      <input
        data-write=""
        disabled={!can}
        type="file"
        accept={accept}
        hidden
        data-testid={testid}
        onChange={async (e) => {
          const file = e.target.files?.[0];
          e.target.value = ""; // the same file again is a change too
          if (file) await onFile(file.name, await file.text());
        }}
      />
    </label>
  );
}

/** A button that changes something: disabled (with the reason) when the role may not. */
export function WriteButton({
  role = "operator",
  disabled,
  title,
  className,
  busy,
  children,
  ...rest
}: ButtonHTMLAttributes<HTMLButtonElement> & { role?: Role; busy?: boolean }) {
  const can = useCan(role);
  return (
    <button
      {...rest}
      data-write=""
      className={className ?? "btn"}
      disabled={!can || disabled || busy}
      title={!can ? roleNeeded(role) : title}
      aria-busy={busy || undefined}
    >
      {children}
    </button>
  );
}

/** A labelled form field with inline help and the problem with its value (the form's own check
 * or the API's message for it). */
export function Field({
  label,
  help,
  error,
  children,
  hint,
  wide,
  testid,
}: {
  label: ReactNode;
  help?: ReactNode;
  error?: ReactNode;
  hint?: ReactNode;
  children: (id: string, describedBy: string) => ReactNode;
  wide?: boolean;
  testid?: string;
}) {
  const id = useId();
  const err = `${id}-err`;
  const hlp = `${id}-help`;
  return (
    <div className={`field${error ? " has-error" : ""}${wide ? " wide" : ""}`} data-field={testid}>
      <label htmlFor={id} className="field-label">
        {label}
      </label>
      {hint && <div className="field-hint">{hint}</div>}
      {children(id, [error ? err : "", help ? hlp : ""].filter(Boolean).join(" "))}
      {error && (
        <div className="field-error" id={err} role="alert" data-error-for={testid}>
          {error}
        </div>
      )}
      {help && (
        <div className="field-help" id={hlp}>
          {help}
        </div>
      )}
    </div>
  );
}

/** A folded explanation: "What is this?" */
export function Explain({ summary, children, open }: { summary: ReactNode; children: ReactNode; open?: boolean }) {
  return (
    <details className="explain" open={open}>
      <summary>{summary}</summary>
      <div className="explain-body">{children}</div>
    </details>
  );
}

export function Tabs<T extends string>({
  tabs,
  active,
  onSelect,
}: {
  tabs: { key: T; label: ReactNode }[];
  active: T;
  onSelect: (key: T) => void;
}) {
  return (
    <div className="tabs" role="tablist">
      {tabs.map((t) => (
        <button
          key={t.key}
          role="tab"
          data-nav=""
          aria-selected={t.key === active}
          className={`tab${t.key === active ? " active" : ""}`}
          onClick={() => onSelect(t.key)}
        >
          {t.label}
        </button>
      ))}
    </div>
  );
}

export function Notice({ kind = "info", children, title }: { kind?: "info" | "warn" | "error" | "ok"; children: ReactNode; title?: ReactNode }) {
  return (
    <div className={`notice ${kind}`} role={kind === "error" ? "alert" : "status"}>
      {title && <div className="notice-title">{title}</div>}
      <div>{children}</div>
    </div>
  );
}

export function Stat({ label, value, sub, testid }: { label: ReactNode; value: ReactNode; sub?: ReactNode; testid?: string }) {
  return (
    <div className="stat" data-testid={testid}>
      <div className="stat-label">{label}</div>
      <div className="stat-value">{value}</div>
      {sub && <div className="stat-sub">{sub}</div>}
    </div>
  );
}

/** Show a little more each time ("Show 100 more"). */
export function useShowMore(step = 100): [number, (total: number) => ReactNode] {
  const [n, setN] = useState(step);
  return [
    n,
    (total: number) =>
      total > n ? (
        <button className="btn link" data-nav="" onClick={() => setN(n + step)}>
          Show {Math.min(step, total - n)} more of {total}
        </button>
      ) : null,
  ];
}

export function Loading({ what = "Loading" }: { what?: string }) {
  return <div className="loading">{what}…</div>;
}
