/**
 * The signal expression's check, as you type: the same grammar, messages and columns as the
 * service's parser (backend/changecal/method/expression.py), so the form says what the service
 * would say before anything is sent. The service stays the judge: its 422 (with `column`) is shown
 * the same way.
 */

export const GRAMMAR = "A signal is a sum of channels with optional factors, e.g. sensor1 - sensor2 or 0.5*sensor1 + 2";

export interface ExpressionProblem {
  /** What is wrong, in the integrator's words. */
  problem: string;
  /** Where, counted from 1 (one past the end: the text ends too early). */
  column: number;
  /** How many characters the caret spans (at least 1). */
  length: number;
}

const MAX_LENGTH = 500;
const MAX_CHANNELS = 16;
const MAX_NAME_LENGTH = 64;
const MAX_COEFFICIENT = 1e9;
const OPERATOR_WORDS = new Set(["times", "mal", "fois", "by", "plus", "minus", "and"]);

type Kind = "number" | "name" | "op";
type Token = [Kind, string, number];

const TOKEN = /([ \t\n\r\f\v]+)|((?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)|([A-Za-z_][A-Za-z0-9_]*)|([-+*])/y;

class Problem extends Error {
  constructor(
    public problem: string,
    public position: number,
    public length = 1,
  ) {
    super(problem);
  }
}

/** Python's "%g" for the numbers the messages name (1e+09, 1.2e+09, 2e+09). */
function g(v: number): string {
  if (v === 0) return "0";
  const exp = Math.floor(Math.log10(Math.abs(v)));
  if (exp < -4 || exp >= 6) {
    const [m, e] = v.toExponential(5).split("e");
    const mant = m.replace(/\.?0+$/, "");
    const n = Number(e);
    return `${mant}e${n < 0 ? "-" : "+"}${String(Math.abs(n)).padStart(2, "0")}`;
  }
  return String(Number(v.toPrecision(6)));
}

function badCharacter(text: string, position: number, tokens: Token[]): Problem {
  const char = [...text.slice(position)][0] ?? text[position];
  const last = tokens[tokens.length - 1];
  if (char === "(" && last && last[0] === "name" && !text.slice(last[2] + last[1].length, position).trim()) {
    return new Problem(
      `Functions such as ${last[1]}(…) are not available: only channels, numbers, +, - and * (a number times a channel)`,
      last[2],
      position - last[2] + 1,
    );
  }
  if (char === "(" || char === ")")
    return new Problem("Parentheses are not available: multiply each channel out, e.g. 0.5*sensor1 - 0.5*sensor2 for 0.5*(sensor1 - sensor2)", position);
  if (char === "/") return new Problem("Division is not available: write the factor, e.g. 0.5*sensor1 for sensor1/2", position);
  if (/^[\p{L}\p{N}_.]$/u.test(char)) return new Problem(`'${char}' cannot be part of a channel name: use letters A-Z and a-z, digits and _`, position);
  if (char === "^") return new Problem("Powers are not available: the signal is linear in its channels", position);
  return new Problem(`'${char}' is not available: only channels, numbers, +, - and *`, position);
}

function tokenise(text: string): Token[] {
  const tokens: Token[] = [];
  let position = 0;
  while (position < text.length) {
    TOKEN.lastIndex = position;
    const m = TOKEN.exec(text);
    if (!m || m.index !== position) throw badCharacter(text, position, tokens);
    if (m[1] === undefined) {
      const kind: Kind = m[2] !== undefined ? "number" : m[3] !== undefined ? "name" : "op";
      tokens.push([kind, m[0], position]);
    }
    position = TOKEN.lastIndex;
  }
  return tokens;
}

class Parser {
  index = 0;
  coefficients = new Map<string, [number, number, number]>();
  constant = 0;
  constructor(
    private text: string,
    private tokens: Token[],
  ) {}

  parse(): string[] {
    this.term(this.sign(true));
    while (this.index < this.tokens.length) {
      const t = this.tokens[this.index];
      if (!(t[0] === "op" && (t[1] === "+" || t[1] === "-"))) throw this.missingOperator();
      this.term(this.sign(false));
    }
    return this.result();
  }

  peek(): Token | undefined {
    return this.tokens[this.index];
  }

  unexpected(expected = "a channel or a number"): Problem {
    const token = this.peek();
    const before = this.index ? this.tokens[this.index - 1] : undefined;
    if (!token) return new Problem(`The signal ends too early${before ? ` after '${before[1]}'` : ""}: ${expected} must follow`, this.text.length);
    const [kind, word, at] = token;
    if (word === "*" && before && before[1] === "*") return new Problem("Powers (**) are not available: the signal is linear in its channels", before[2], 2);
    if (kind === "op" && before && before[0] === "op")
      return new Problem(`'${word}' right after '${before[1]}': write one operator between two terms, then ${expected}`, at);
    return new Problem(`'${word}' where ${expected} should be`, at, word.length);
  }

  missingOperator(): Problem {
    const [kind, word, at] = this.tokens[this.index];
    const last = this.tokens[this.index - 1];
    if (
      kind === "name" &&
      last[0] === "name" &&
      this.index >= 2 &&
      this.tokens[this.index - 2][0] === "number" &&
      (last[1].length === 1 || OPERATOR_WORDS.has(last[1].toLowerCase()))
    ) {
      const number = this.tokens[this.index - 2][1];
      return new Problem(`'${last[1]}' is not an operator: between ${number} and ${word} write +, - or * (e.g. ${number}*${word})`, last[2], last[1].length);
    }
    if (kind === "op") return new Problem("A channel takes one factor only: '*' after a complete term (e.g. 6*sensor1, not 2*sensor1*3)", at);
    return new Problem(`Missing operator between ${last[1]} and ${word}: write +, - or * (e.g. ${last[1]} - ${word})`, at, word.length);
  }

  sign(optional: boolean): number {
    const t = this.peek();
    if (t && t[0] === "op" && (t[1] === "+" || t[1] === "-")) {
      this.index += 1;
      return t[1] === "-" ? -1 : 1;
    }
    if (optional) return 1;
    throw this.unexpected();
  }

  isStar(): boolean {
    return this.peek()?.[1] === "*";
  }

  take(kind: Kind, expected: string): Token {
    const t = this.peek();
    if (!t || t[0] !== kind) {
      if (t && t[0] === "name" && kind === "number")
        throw new Problem(`Two channels cannot be multiplied ('${t[1]}' after '*'): a factor is a number, e.g. 0.5*sensor1`, t[2], t[1].length);
      throw this.unexpected(expected);
    }
    this.index += 1;
    return t;
  }

  term(sign: number): void {
    const t = this.peek();
    if (t && t[0] === "number") {
      const value = this.number(this.take("number", "a number"));
      if (this.isStar()) {
        this.index += 1;
        this.addChannel(this.take("name", "a channel (a factor multiplies a channel, e.g. 2*sensor1)"), sign * value);
      } else if (this.peek()?.[0] === "name") {
        this.addChannel(this.take("name", "a channel"), sign * value);
      } else {
        this.constant += sign * value;
        this.checkSize(this.constant, t[2], t[1].length);
      }
    } else if (t && t[0] === "name") {
      const name = this.take("name", "a channel");
      let value = 1;
      if (this.isStar()) {
        this.index += 1;
        value = this.number(this.take("number", "a number (the factor, e.g. sensor1*0.5)"));
      }
      this.addChannel(name, sign * value);
    } else throw this.unexpected();
  }

  number(t: Token): number {
    const value = Number(t[1]);
    if (!Number.isFinite(value)) throw new Problem(`The number '${t[1]}' is not finite`, t[2], t[1].length);
    this.checkSize(value, t[2], t[1].length);
    return value;
  }

  checkSize(value: number, position: number, length = 1): void {
    if (Math.abs(value) > MAX_COEFFICIENT) throw new Problem(`The number ${g(value)} is larger than ${g(MAX_COEFFICIENT)}`, position, length);
  }

  addChannel(t: Token, coefficient: number): void {
    const [, name, position] = t;
    if (name.length > MAX_NAME_LENGTH) throw new Problem(`The channel name is longer than ${MAX_NAME_LENGTH} characters`, position, name.length);
    const entry = this.coefficients.get(name);
    if (!entry) {
      if (this.coefficients.size === MAX_CHANNELS) throw new Problem(`More than ${MAX_CHANNELS} channels: ${name} is the ${MAX_CHANNELS + 1}th`, position, name.length);
      this.coefficients.set(name, [coefficient, Math.abs(coefficient), position]);
    } else {
      entry[0] += coefficient;
      entry[1] += Math.abs(coefficient);
      if (Math.abs(entry[0]) > MAX_COEFFICIENT)
        throw new Problem(`The factors of ${name} add up to ${g(entry[0])}, more than ${g(MAX_COEFFICIENT)}`, position, name.length);
    }
  }

  result(): string[] {
    if (!this.coefficients.size) {
      const stripped = this.text.trim();
      throw new Problem("Name at least one channel: numbers alone never change", this.text.indexOf(stripped[0]), stripped.length);
    }
    for (const [name, [total, magnitude, position]] of this.coefficients) {
      if (Math.abs(total) <= 1e-12 * magnitude) throw new Problem(`${name} cancels out (its factors add up to 0)`, position, name.length);
    }
    return [...this.coefficients.keys()].sort();
  }
}

/** The channels of a valid expression, or the problem (with its column) of an invalid one. */
export function checkExpression(text: string): { channels: string[] } | ExpressionProblem {
  try {
    if (text.length > MAX_LENGTH) throw new Problem(`The signal is longer than ${MAX_LENGTH} characters`, MAX_LENGTH);
    if (!text.trim()) throw new Problem("The signal is empty: name at least one channel", 0);
    return { channels: new Parser(text, tokenise(text)).parse() };
  } catch (e) {
    if (e instanceof Problem) return { problem: e.problem, column: e.position + 1, length: Math.max(1, e.length) };
    throw e;
  }
}

/** The message as the service words it: the problem, its column, the grammar. */
export function expressionMessage(p: ExpressionProblem): string {
  return `${p.problem} (column ${p.column}). ${GRAMMAR}`;
}
