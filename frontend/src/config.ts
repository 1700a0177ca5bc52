// Small run-time configuration, without a rebuild.
//
// The 3D view of the simulated cell (sim/view.py) runs on its own port. Its address is, in order:
//   1. `?view=http://host:8080` in the app's address, for that page load only,
//   2. what the service says (`GET /api/v1/info` → `view_url`; `make run` sets it),
//   3. an address remembered in this browser,
// and none otherwise: a service without a simulated cell shows no 3D-view link and the page
// probes nothing (it used to guess http://<this host>:8080 and probe it on every page load).
// A `?view=` never changes this browser's setting by itself: a link someone sends must not
// repoint the 3D-view link for good. Beside the link, "Keep" remembers the `?view=` address in
// this browser; `?view=` with nothing after it leaves the remembered address out for that page
// load and offers "Forget". Only http: and https: addresses are used (anything else is ignored
// and said so).
const VIEW_KEY = "changecal.view";

export interface ViewAddress {
  /** Where the link points on this page load; null: no 3D view is known (no link). */
  url: string | null;
  /** The `?view=` of this page's address ("" asks to forget the remembered address); null: none. */
  asked: string | null;
  /** The address remembered in this browser, if any. */
  remembered: string | null;
  /** A `?view=` that is not an http(s) address, ignored. */
  refused: string | null;
}

function httpAddress(v: string): boolean {
  try {
    return ["http:", "https:"].includes(new URL(v).protocol);
  } catch {
    return false;
  }
}

function fromAddress(): { asked: string | null; refused: string | null } {
  const params = new URLSearchParams(window.location.search);
  if (!params.has("view")) return { asked: null, refused: null };
  const v = params.get("view")?.trim() ?? "";
  if (v && !httpAddress(v)) return { asked: null, refused: v };
  return { asked: v, refused: null };
}

function remembered(): string | null {
  try {
    const saved = localStorage.getItem(VIEW_KEY);
    return saved && httpAddress(saved) ? saved : null;
  } catch {
    return null; // storage disabled
  }
}

/** Remember `url` as this browser's 3D-view address (null: forget it); the user's choice only. */
export function rememberView(url: string | null): void {
  try {
    if (url) localStorage.setItem(VIEW_KEY, url);
    else localStorage.removeItem(VIEW_KEY);
  } catch {
    /* storage disabled */
  }
}

/** The service's view address, as seen from this browser: a loopback or 0.0.0.0 host becomes ours. */
function fromService(serviceUrl: string | null | undefined): string | null {
  if (!serviceUrl) return null;
  try {
    const u = new URL(serviceUrl);
    const mine = window.location.hostname;
    if (mine && ["127.0.0.1", "localhost", "0.0.0.0", "[::1]", "[::]"].includes(u.hostname) && !["127.0.0.1", "localhost"].includes(mine))
      u.hostname = mine;
    return u.toString();
  } catch {
    return serviceUrl;
  }
}

export function viewAddress(serviceUrl?: string | null): ViewAddress {
  const { asked, refused } = fromAddress();
  const saved = remembered();
  const url =
    asked ||
    fromService(serviceUrl) ||
    (asked === "" ? null : saved) ||
    null;
  return { url, asked, remembered: saved, refused };
}

export function viewUrl(serviceUrl?: string | null): string | null {
  return viewAddress(serviceUrl).url;
}
