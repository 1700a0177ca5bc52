// Words and numbers as integrators read them: task units (mm, °), sources in plain words.
import type { Coordinate, Mapping } from "./api/client";

export const COORDINATES: { value: Coordinate; label: string; unit: string }[] = [
  { value: "translation_x", label: "Translation along x", unit: "mm" },
  { value: "translation_y", label: "Translation along y", unit: "mm" },
  { value: "translation_z", label: "Translation along z", unit: "mm" },
  { value: "rotation_x", label: "Rotation about x", unit: "deg" },
  { value: "rotation_y", label: "Rotation about y", unit: "deg" },
  { value: "rotation_z", label: "Rotation about z", unit: "deg" },
];

export function coordinateLabel(c: string): string {
  return COORDINATES.find((x) => x.value === c)?.label ?? c;
}

/** "mm" stays "mm"; "deg" is shown as "°". */
export function unitSymbol(unit: string): string {
  return unit === "deg" || unit === "degree" || unit === "degrees" ? "°" : unit;
}

function digitsFor(v: number): number {
  const a = Math.abs(v);
  if (a === 0) return 1;
  if (a >= 100) return 1;
  if (a >= 10) return 1;
  if (a >= 1) return 2;
  return 3;
}

export function num(v: number | null | undefined, digits?: number): string {
  if (v === null || v === undefined || !Number.isFinite(v)) return "–";
  let s = v.toFixed(digits ?? digitsFor(v));
  if (digits === undefined && s.includes(".")) s = s.replace(/\.?0+$/, "");
  return s.replace(/^-(0\.?0*)$/, "$1");
}

/** A value in the mapping's unit: "+12.3 mm", "−1.25°". */
export function qty(v: number | null | undefined, unit: string, opts: { sign?: boolean; digits?: number } = {}): string {
  if (v === null || v === undefined || !Number.isFinite(v)) return "–";
  const sign = opts.sign ?? true;
  let s = num(v, opts.digits);
  if (sign && v > 0 && !/^0\.?0*$/.test(s)) s = `+${s}`;
  s = s.replace(/^-/, "−");
  const u = unitSymbol(unit);
  return u === "°" ? `${s}°` : `${s} ${u}`;
}

/** A signal value, in sensor units. */
export function sig(v: number | null | undefined, sign = true): string {
  if (v === null || v === undefined || !Number.isFinite(v)) return "–";
  let s = num(v, Math.abs(v) >= 10 ? 1 : 2); // fixed decimals: signals line up in tables
  if (sign && v > 0) s = `+${s}`;
  return s.replace(/^-/, "−");
}

export function pct(rate: number | null | undefined): string {
  if (rate === null || rate === undefined || !Number.isFinite(rate)) return "–";
  return `${Math.round(rate * 100)} %`;
}

export const SOURCES: { key: string; label: string; colour: string; help: string }[] = [
  { key: "search", label: "Search", colour: "#d62728", help: "the estimate was wrong; the robot's search found the part" },
  {
    key: "confirmed_estimate",
    label: "Right first time",
    colour: "#2ca02c",
    help: "the estimate was right: the part was within ± the tolerance of it (learned as that interval, unless the controller measured the offset)",
  },
  { key: "manual_guidance", label: "Guided by hand", colour: "#9467bd", help: "a person jogged the robot onto the part" },
  { key: "corrective_loop", label: "Corrective loop", colour: "#ff7f0e", help: "learned from the moves of a corrective loop" },
  { key: "seed", label: "Seed / import", colour: "#8c564b", help: "entered by hand or imported (e.g. from a datasheet)" },
];

export function sourceInfo(key: string) {
  return SOURCES.find((s) => s.key === key) ?? { key, label: key, colour: "#555", help: "" };
}

/** A moment with its date, always ("today" for today's): a history is read days later. */
export function when(iso: string | null | undefined, now = new Date()): string {
  if (!iso) return "–";
  const d = new Date(iso);
  if (Number.isNaN(d.getTime())) return "–";
  const time = d.toLocaleTimeString(undefined, { hour: "2-digit", minute: "2-digit", second: "2-digit" });
  if (d.toDateString() === now.toDateString()) return `today ${time}`;
  const sameYear = d.getFullYear() === now.getFullYear();
  const date = d.toLocaleDateString(undefined, sameYear ? { day: "numeric", month: "short" } : { day: "numeric", month: "short", year: "numeric" });
  return `${date} ${time}`;
}

export function ago(iso: string | null | undefined, now = Date.now()): string {
  if (!iso) return "";
  const s = Math.max(0, Math.round((now - new Date(iso).getTime()) / 1000));
  if (s < 5) return "just now";
  if (s < 60) return `${s} s ago`;
  const m = Math.round(s / 60);
  if (m < 60) return `${m} min ago`;
  const h = Math.round(m / 60);
  if (h < 48) return `${h} h ago`;
  return `${Math.round(h / 24)} days ago`;
}

export function caseText(m: Pick<Mapping, "motion_alters_signal">): string {
  return m.motion_alters_signal
    ? "The robot's motion alters the signal: a corrective loop moves until the signal is back at the reference."
    : "The robot's motion does not alter the signal: estimate, move, check.";
}

export function caseShort(m: Pick<Mapping, "motion_alters_signal">): string {
  return m.motion_alters_signal ? "Corrective loop" : "Estimate & check";
}

export function median(values: number[]): number | null {
  const v = values.filter((x) => Number.isFinite(x)).sort((a, b) => a - b);
  if (!v.length) return null;
  const mid = Math.floor(v.length / 2);
  return v.length % 2 ? v[mid] : (v[mid - 1] + v[mid]) / 2;
}

/** A plain decimal number, optionally signed and with an exponent: "-3.5", "+2", ".5", "1e-3". */
const DECIMAL = /^[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?$/;

/** Whether `text` is exactly a plain decimal number (nothing around it). */
export const isPlainDecimal = (text: string): boolean => DECIMAL.test(text);

/** Parse a number as a person types it ("1,5" or "1.5", "−2" with a minus sign); the raw text
 * when it is not a plain decimal number. JavaScript's Number() would also read "0x10" as 16,
 * "0b1" as 1 and "Infinity", which nobody means in a form or a CSV file. */
export function parseNumber(text: string): number | string | undefined {
  const t = text.trim();
  if (t === "") return undefined;
  const plain = t.replace(/,/, ".").replace(/−/g, "-");
  const n = DECIMAL.test(plain) ? Number(plain) : NaN;
  return Number.isFinite(n) ? n : t;
}

/** The estimators a mapping can use, in the words of the settings form and the mapping page. */
export const ESTIMATORS: { value: string; label: string; short: string; help: string }[] = [
  {
    value: "auto",
    label: "Chosen from the data (recommended)",
    short: "chosen from the data",
    help: "chosen from the data: smooth spline, PCHIP, linear or sensor-shaped curve, by cross-validated error",
  },
  {
    value: "smooth",
    label: "Smooth spline (smooths as much as the noise asks)",
    short: "smooth spline",
    help: "a monotone penalised spline whose smoothing is chosen by cross-validation: it does not follow the noise of single points",
  },
  {
    value: "rational",
    label: "Sensor-shaped curve, fitted",
    short: "sensor-shaped curve",
    help: "fits the a/(distance + b) shape of infrared distance sensors (and straight lines)",
  },
  {
    value: "pchip",
    label: "PCHIP: smooth curve through the points (monotone cubic)",
    short: "PCHIP",
    help: "a monotone cubic through every learned point",
  },
  { value: "linear", label: "Straight segments (the paper's)", short: "linear", help: "straight lines between the learned points, as in the paper" },
];

export function estimatorInfo(kind: string) {
  return ESTIMATORS.find((e) => e.value === kind) ?? { value: kind, label: kind, short: kind, help: "" };
}

/** A tuple's uncertainty in x: "±10 mm", or "exact". */
export function uncertaintyText(u: number | null | undefined, unit: string): string {
  return u && u > 0 ? `±${qty(u, unit, { sign: false })}` : "exact";
}

/** The service's rule for a tolerance nobody set: 2 · noise band / |initial slope|, within 1–10 % of the range span
 * (a preview in the form; the service's own value is what the mapping shows). */
export function derivedTolerance(noiseBand: number, initialSlope: number, lo: number, hi: number): number | null {
  const span = hi - lo;
  if (![noiseBand, initialSlope, lo, hi].every(Number.isFinite) || !(span > 0) || initialSlope === 0) return null;
  const raw = (2 * Math.abs(noiseBand)) / Math.abs(initialSlope);
  return Math.min(Math.max(raw, span / 100), span / 10);
}

export const NOISE_SOURCES: Record<string, string> = {
  reference: "measured from the reference's readings",
  readings: "measured from requests with several readings",
  noise_band: "not measured yet: the noise band / 3",
};

/** A round number near `v` (two significant digits): example values that look typed by hand. */
function roundish(v: number): number {
  if (v === 0) return 0;
  const p = Math.pow(10, Math.floor(Math.log10(Math.abs(v))) - 1);
  return Math.round(v / p) * p;
}

/**
 * An example seed file for this mapping: four points inside its range (never the demo's
 * −200 … 200 mm on a 0–15 mm mapping), with signal changes of a made-up curve in its units,
 * 0 at the reference and a few noise bands wide, falling or rising as the first guess assumes.
 */
export function exampleSeedFile(m: { range_lo: number; range_hi: number; noise_band: number; initial_slope?: number | null }): string {
  const { range_lo: lo, range_hi: hi } = m;
  const sign = (m.initial_slope ?? -1) >= 0 ? 1 : -1;
  const scale = Math.max(m.noise_band, 1e-6) * 12;
  const rows = [0.1, 0.35, 0.65, 0.9].map((q, i) => {
    const x = roundish(lo + q * (hi - lo));
    const u = x / Math.max(Math.abs(lo), Math.abs(hi)); // 0 at the reference, ±1 at the far end
    const s = roundish(sign * scale * Math.tanh(1.3 * u));
    return `${num(x)},${num(s)},${i % 2 ? "measured by hand" : "datasheet"}`;
  });
  return ["x,s,note", ...rows].join("\n");
}

/** A mapping of several coordinates' shape in words: "2 coordinates from 2 signals". */
export function ndShape(n: number, m: number): string {
  return `${n === 1 ? "1 coordinate" : `${n} coordinates`} from ${m === 1 ? "1 signal" : `${m} signals`}`;
}
