import { useRef, useState, type FormEvent } from "react";
import { ApiError, authHeaders, type WhoAmI } from "../api/client";

/** Asks for an API token where the service requires one; the token is kept in this browser. */
export function SignIn({ reason, onSignedIn, onCancel }: { reason?: string | null; onSignedIn: (token: string, who: WhoAmI) => void; onCancel?: () => void }) {
  const [token, setToken] = useState("");
  const [error, setError] = useState<string | null>(null);
  const [busy, setBusy] = useState(false);
  const input = useRef<HTMLInputElement>(null);

  async function submit(e: FormEvent) {
    e.preventDefault();
    setError(null);
    const t = token.trim();
    // the service's tokens are "cc_" and 43 more characters: say so before asking it
    const own = !t ? "Paste your API token: it starts with cc_" : !t.startsWith("cc_") ? "An API token starts with cc_: paste the whole token" : null;
    if (own) {
      setError(own);
      input.current?.focus();
      return;
    }
    setBusy(true);
    try {
      const res = await fetch("/api/v1/whoami", { headers: { Accept: "application/json", ...authHeaders(t) } });
      const body = await res.json().catch(() => ({}));
      if (!res.ok) throw new ApiError(res.status, body.detail ?? `${res.status}`);
      onSignedIn(t, body as WhoAmI);
    } catch (err) {
      setError(err instanceof ApiError && err.status === 401 ? "This token is not known to the service, or it was revoked." : (err as Error).message);
    } finally {
      setBusy(false);
      input.current?.focus();
    }
  }

  return (
    <div className="signin" data-testid="signin">
      <form className="card signin-card" onSubmit={submit}>
        <h1>ChangeCal</h1>
        <p>
          This ChangeCal service is reachable from the network, so it asks who you are. Paste the API token you were given. It is kept in this browser
          until you sign out.
        </p>
        {reason && <p className="notice warn">{reason}</p>}
        <label className="field-label" htmlFor="token">
          API token
        </label>
        <input
          id="token"
          name="token"
          type="password"
          autoComplete="off"
          placeholder="cc_…"
          value={token}
          ref={input}
          aria-invalid={error ? true : undefined}
          aria-describedby={error ? "token-error" : undefined}
          onChange={(e) => {
            setToken(e.target.value);
            setError(null);
          }}
          autoFocus
        />
        {error && (
          <div className="field-error" role="alert" id="token-error" data-error-for="token">
            {error}
          </div>
        )}
        <div className="actions">
          <button className="btn primary" type="submit" disabled={busy}>
            Sign in
          </button>
          {onCancel && (
            <button className="btn" type="button" onClick={onCancel}>
              Back
            </button>
          )}
        </div>
        <details className="explain">
          <summary>No token?</summary>
          <div className="explain-body">
            An administrator creates one on the ChangeCal machine, e.g.{" "}
            <code>changecal tokens create --name your-name --role operator</code>. A <b>viewer</b> token sees everything and changes nothing; an{" "}
            <b>operator</b> token may also configure mappings, record references, answer guidance steps and edit learned points.
          </div>
        </details>
      </form>
    </div>
  );
}
