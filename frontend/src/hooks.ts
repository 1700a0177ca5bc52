import { createContext, useCallback, useContext, useEffect, useRef, useState } from "react";
import type { ApiEvent, Role, WhoAmI } from "./api/client";
import { stream, type StreamStatus } from "./api/events";

// ------------------------------------------------------------------ who is signed in

const RANK: Record<Role, number> = { viewer: 0, controller: 1, operator: 2, admin: 3 };

export interface Session {
  who: WhoAmI;
  signOut: () => void;
  signIn: () => void;
}

export const SessionContext = createContext<Session | null>(null);

export function useSession(): Session {
  const s = useContext(SessionContext);
  if (!s) throw new Error("no session");
  return s;
}

/** Whether the signed-in role may do what needs `role`. */
export function useCan(role: Role = "operator"): boolean {
  const { who } = useSession();
  return RANK[who.role] >= RANK[role];
}

export function roleNeeded(role: Role = "operator"): string {
  return `Needs the ${role} role; you are signed in with a lower one.`;
}

// ------------------------------------------------------------------ loading data

export interface Resource<T> {
  data: T | undefined;
  error: unknown;
  loading: boolean;
  reload: () => void;
}

/** Load `fn` now and whenever `deps` change; `reload()` fetches again, keeping the old data meanwhile. */
export function useResource<T>(fn: (signal: AbortSignal) => Promise<T>, deps: unknown[]): Resource<T> {
  const [data, setData] = useState<T | undefined>(undefined);
  const [error, setError] = useState<unknown>(null);
  const [loading, setLoading] = useState(true);
  const [tick, setTick] = useState(0);
  const fnRef = useRef(fn);
  fnRef.current = fn;
  useEffect(() => {
    const ctrl = new AbortController();
    setLoading(true);
    fnRef
      .current(ctrl.signal)
      .then((d) => {
        if (!ctrl.signal.aborted) {
          setData(d);
          setError(null);
        }
      })
      .catch((e) => {
        if (!ctrl.signal.aborted && (e as Error)?.name !== "AbortError") setError(e);
      })
      .finally(() => {
        if (!ctrl.signal.aborted) setLoading(false);
      });
    return () => ctrl.abort();
    // eslint-disable-next-line react-hooks/exhaustive-deps
  }, [...deps, tick]);
  const reload = useCallback(() => setTick((t) => t + 1), []);
  return { data, error, loading, reload };
}

// ------------------------------------------------------------------ live updates

/** Call `onEvent` for every event from the service's stream (filtered by `match`). */
export function useEvents(onEvent: (ev: ApiEvent) => void, match: (ev: ApiEvent) => boolean = () => true): void {
  const ref = useRef({ onEvent, match });
  ref.current = { onEvent, match };
  useEffect(
    () =>
      stream.subscribe((ev) => {
        if (ref.current.match(ev)) ref.current.onEvent(ev);
      }),
    [],
  );
}

/** Call `refresh` (debounced) whenever an event matching `match` arrives. */
export function useLiveRefresh(refresh: () => void, match: (ev: ApiEvent) => boolean, delayMs = 120): void {
  const timer = useRef<number | undefined>(undefined);
  const ref = useRef(refresh);
  ref.current = refresh;
  useEvents(() => {
    window.clearTimeout(timer.current);
    timer.current = window.setTimeout(() => ref.current(), delayMs);
  }, match);
  useEffect(() => () => window.clearTimeout(timer.current), []);
}

export function useStreamStatus(): StreamStatus {
  const [s, setS] = useState<StreamStatus>(stream.status);
  useEffect(() => stream.onStatus(setS), []);
  return s;
}

/** Re-render every `ms` (for "3 s ago" texts). */
export function useNow(ms = 5000): number {
  const [now, setNow] = useState(Date.now());
  useEffect(() => {
    const t = window.setInterval(() => setNow(Date.now()), ms);
    return () => window.clearInterval(t);
  }, [ms]);
  return now;
}

// ------------------------------------------------------------------ routing (hash based: the service serves one index.html)

export function useRoute(): string[] {
  const parse = () =>
    (window.location.hash.replace(/^#\/?/, "").split("?")[0] || "mappings").split("/").filter(Boolean).map(decodeURIComponent);
  const [route, setRoute] = useState<string[]>(parse);
  useEffect(() => {
    const on = () => setRoute(parse());
    window.addEventListener("hashchange", on);
    return () => window.removeEventListener("hashchange", on);
  }, []);
  return route;
}

/** The `?a=1&b=2` part of the hash route (e.g. `#/mappings/3/function?drift=2`). */
export function useHashQuery(): URLSearchParams {
  const parse = () => new URLSearchParams(window.location.hash.split("?")[1] ?? "");
  const [query, setQuery] = useState<URLSearchParams>(parse);
  useEffect(() => {
    const on = () => setQuery(parse());
    window.addEventListener("hashchange", on);
    return () => window.removeEventListener("hashchange", on);
  }, []);
  return query;
}

export function go(path: string): void {
  window.location.hash = `#/${path.replace(/^\/?/, "")}`;
}
