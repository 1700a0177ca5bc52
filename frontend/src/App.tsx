import { useCallback, useEffect, useState } from "react";
import { allMappings, api, ApiError, getToken, messageOf, onUnauthorized, setToken, type WhoAmI } from "./api/client";
import { stream } from "./api/events";
import { Notice } from "./components/ui";
import { rememberView, viewAddress } from "./config";
import { PendingProvider, usePending } from "./guidance";
import { go, SessionContext, useResource, useRoute, useStreamStatus } from "./hooks";
import { GuidancePage, instruction } from "./pages/GuidancePage";
import { MappingEditor } from "./pages/MappingEditor";
import { MappingPage } from "./pages/MappingPage";
import { MappingsList } from "./pages/MappingsList";
import { NdMappingEditor } from "./pages/NdMappingEditor";
import { NdMappingPage } from "./pages/NdMappingPage";
import { SignIn } from "./pages/SignIn";

type Boot = { state: "loading" } | { state: "signin"; reason: string | null } | { state: "ready"; who: WhoAmI } | { state: "down"; message: string };

export function App() {
  const [boot, setBoot] = useState<Boot>({ state: "loading" });
  const [signingIn, setSigningIn] = useState(false);

  const start = useCallback(async (reason: string | null = null) => {
    try {
      const who = await api("whoami");
      setBoot({ state: "ready", who });
      stream.restart();
    } catch (err) {
      if (err instanceof ApiError && err.status === 401) {
        const had = getToken();
        setToken(null);
        stream.stop();
        setBoot({ state: "signin", reason: had ? "Your saved token was not accepted (unknown or revoked). Please sign in again." : reason });
      } else setBoot({ state: "down", message: messageOf(err) });
    }
  }, []);

  useEffect(() => {
    void start();
    onUnauthorized(() => {
      if (!getToken()) return;
      setToken(null);
      stream.stop();
      setBoot({ state: "signin", reason: "Your token is no longer accepted (unknown or revoked). Please sign in again." });
    });
    return () => onUnauthorized(null);
  }, [start]);

  if (boot.state === "loading") return <div className="loading page">Connecting to ChangeCal…</div>;
  if (boot.state === "down")
    return (
      <div className="signin">
        <Notice kind="error" title="ChangeCal cannot be reached">
          {boot.message} <button className="btn small" onClick={() => void start()}>Try again</button>
        </Notice>
      </div>
    );
  if (boot.state === "signin" || signingIn)
    return (
      <SignIn
        reason={boot.state === "signin" ? boot.reason : null}
        onCancel={signingIn ? () => setSigningIn(false) : undefined}
        onSignedIn={(token) => {
          setToken(token);
          setSigningIn(false);
          void start();
        }}
      />
    );

  const who = boot.who;
  const session = {
    who,
    signOut: () => {
      setToken(null);
      void start("You have signed out.");
    },
    signIn: () => setSigningIn(true),
  };
  return (
    <SessionContext.Provider value={session}>
      <PendingProvider>
        <Shell who={who} onSignOut={session.signOut} onSignIn={session.signIn} />
      </PendingProvider>
    </SessionContext.Provider>
  );
}

function Shell({ who, onSignOut, onSignIn }: { who: WhoAmI; onSignOut: () => void; onSignIn: () => void }) {
  const route = useRoute();
  const { steps } = usePending();
  const live = useStreamStatus();
  const signedIn = Boolean(getToken());
  const top = route[0] ?? "mappings";
  let page;
  if (top === "guidance") page = <GuidancePage />;
  else if (top === "mappings" && route[1] === "new")
    page = (
      <div className="new-mapping" data-testid="new-mapping-page">
        <header className="page-head">
          <div>
            <div className="crumbs">
              <a href="#/mappings">Mappings</a> /
            </div>
            <h1>New mapping</h1>
            <p className="muted">
              One mapping is one correction the robot learns: which coordinate of the part changes, which sensor signal shows it, and how far the robot
              may correct. Everything can be changed later; every change is kept in the history.
            </p>
          </div>
        </header>
        <section className="card">
          <MappingEditor />
        </section>
      </div>
    );
  else if (top === "mappings" && route[1] && /^\d+$/.test(route[1])) page = <MappingPage id={Number(route[1])} tab={route[2]} />;
  else if (top === "nd-mappings" && route[1] === "new")
    page = (
      <div className="new-mapping" data-testid="new-nd-mapping-page">
        <header className="page-head">
          <div>
            <div className="crumbs">
              <a href="#/mappings">Mappings</a> /
            </div>
            <h1>New mapping of several coordinates</h1>
            <p className="muted">
              One mapping that learns several coordinates of the part together from several signals, e.g. a peg's offset in x and y from a wrist
              force sensor's Fx and Fy, when every signal feels every coordinate. Its corrective loop moves in all of them at once (Broyden's method).
            </p>
          </div>
        </header>
        <section className="card">
          <NdMappingEditor />
        </section>
      </div>
    );
  else if (top === "nd-mappings" && route[1] && /^\d+$/.test(route[1])) page = <NdMappingPage id={Number(route[1])} />;
  else page = <MappingsList />;

  return (
    <div className="app" data-role={who.role}>
      <header className="topbar">
        <a className="brand" href="#/mappings" data-nav="">
          <svg width="22" height="22" viewBox="0 0 16 16" aria-hidden="true">
            <path d="M1 14 C5 13 7 3 15 2" stroke="currentColor" strokeWidth="2.4" fill="none" />
          </svg>
          ChangeCal
        </a>
        <nav className="nav">
          <a href="#/mappings" data-nav="" className={top === "mappings" || top === "nd-mappings" ? "active" : ""}>
            Mappings
          </a>
          <a href="#/guidance" data-nav="" className={top === "guidance" ? "active" : ""} data-testid="nav-guidance">
            Guidance{" "}
            {steps.length > 0 && (
              <span className="badge wait pulse" data-testid="pending-count">
                {steps.length}
              </span>
            )}
          </a>
          <ViewLink />
        </nav>
        <div className="who">
          <span className={`live ${live}`} title={live === "live" ? "Live: changes appear as they happen" : "Reconnecting to the live updates…"}>
            <span className="live-dot" /> {live === "live" ? "live" : live === "connecting" ? "connecting" : "offline"}
          </span>
          <span className="role" data-testid="role">
            {who.tokens_required || signedIn ? (
              <>
                {who.actor} · <b>{who.role}</b>
              </>
            ) : (
              <>open on this machine</>
            )}
          </span>
          {signedIn ? (
            <button className="btn small" data-nav="" onClick={onSignOut} data-testid="signout">
              Sign out
            </button>
          ) : (
            !who.tokens_required && (
              <button className="btn small link" data-nav="" onClick={onSignIn} title="Use an API token (e.g. to see what a viewer sees)">
                Sign in with a token
              </button>
            )
          )}
        </div>
      </header>
      {who.role === "viewer" && (
        <div className="viewer-banner" data-testid="viewer-banner">
          You are signed in as a <b>viewer</b>: you see everything, and every control that changes something is switched off. Changes need an
          operator token.
        </div>
      )}
      <FreshSteps onGuidancePage={top === "guidance"} />
      <main className="main">{page}</main>
    </div>
  );
}

function ViewLink() {
  const [up, setUp] = useState<boolean | null>(null);
  const [, setChoice] = useState(0); // re-read the remembered address after Keep / Forget
  const info = useResource((signal) => api("get_info", { signal }), []);
  const view = viewAddress(info.data?.view_url);
  // until the service has said where its view runs, there is nothing to link or probe
  const target = info.loading && !info.data ? null : view.url;
  const choose = (url: string | null) => {
    rememberView(url);
    setChoice((n) => n + 1);
  };
  useEffect(() => {
    if (!target) return;
    let stop = false;
    // once per page load and every 30 s while the page is shown (not from a tab in the background)
    const probe = () =>
      document.visibilityState === "hidden"
        ? undefined
        : fetch(target, { mode: "no-cors", cache: "no-store" })
            .then(() => !stop && setUp(true))
            .catch(() => !stop && setUp(false));
    void probe();
    const t = window.setInterval(probe, 30000);
    return () => {
      stop = true;
      window.clearInterval(t);
    };
  }, [target]);
  return (
    <>
      {target && (
      <a
        href={target}
        target="_blank"
        rel="noopener"
        data-nav=""
        data-testid="view-link"
        className={up === false ? "off" : ""}
        title={up === false ? `The 3D view of the simulated cell does not answer at ${target} (start it with: python -m sim.view)` : `Open the 3D view of the simulated cell (${target})`}
      >
        3D view of the cell ↗{up === false && <span className="small"> (not running)</span>}
      </a>
      )}
      {view.asked && view.asked !== view.remembered && (
        <button
          className="btn small link"
          data-nav=""
          data-testid="view-keep"
          onClick={() => choose(view.asked)}
          title={`This page's address says the 3D view is at ${view.asked}; that holds for this page only. Keep it for this browser from now on.`}
        >
          Keep this 3D-view address
        </button>
      )}
      {view.asked === "" && view.remembered && (
        <button
          className="btn small link"
          data-nav=""
          data-testid="view-forget"
          onClick={() => choose(null)}
          title={`This page leaves out the 3D-view address remembered in this browser (${view.remembered}). Forget it for good.`}
        >
          Forget the remembered 3D-view address
        </button>
      )}
      {view.refused && (
        <span className="small muted" data-testid="view-refused" title={`view=${view.refused} in this page's address is not an http(s) address`}>
          (view= ignored: not an http(s) address)
        </span>
      )}
    </>
  );
}

function FreshSteps({ onGuidancePage }: { onGuidancePage: boolean }) {
  const { fresh, dismiss } = usePending();
  const mappings = useResource((signal) => allMappings({ signal }), [fresh.length]);
  if (!fresh.length || onGuidancePage) return null;
  const first = fresh[0];
  const name = mappings.data?.find((m) => m.id === first.mapping_id)?.name;
  return (
    <div className="toast" role="alert" data-testid="step-notice">
      <div className="toast-title">
        <svg width="18" height="18" viewBox="0 0 24 24" aria-hidden="true">
          <path d="M12 22a2.5 2.5 0 0 0 2.4-2h-4.8a2.5 2.5 0 0 0 2.4 2zm7-6V11a7 7 0 0 0-5.5-6.8V3a1.5 1.5 0 0 0-3 0v1.2A7 7 0 0 0 5 11v5l-2 2v1h18v-1z" fill="#b7791f" />
        </svg>{" "}
        {fresh.length === 1 ? "A step waits for a person" : `${fresh.length} new steps wait for a person`}
      </div>
      <div className="toast-text">
        {name && <b>{name}: </b>}
        {instruction(first)}
      </div>
      <div className="actions">
        <button
          className="btn primary small"
          data-nav=""
          onClick={() => {
            dismiss();
            go("guidance");
          }}
        >
          Open Guidance
        </button>
        <button className="btn small" data-nav="" onClick={dismiss}>
          Later
        </button>
      </div>
    </div>
  );
}
