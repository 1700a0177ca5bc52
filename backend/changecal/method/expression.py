"""The signal expression of a mapping: a linear combination of named sensor channels.

A mapping's signal is written by the integrator as text such as ``sensor1``,
``sensor1 - sensor2`` or ``0.5*sensor1 + 0.5*sensor2 + 3`` (paper §3.3, Table 2). The text is
tokenised and parsed by a small recursive-descent parser (never ``eval``) into a
:class:`SignalExpression`, which evaluates the signal from one set of channel readings.

Grammar (whitespace is free between tokens)::

    expr    := ['+' | '-'] term (('+' | '-') term)*
    term    := number ['*'] channel | channel ['*' number] | channel | number
    channel := [A-Za-z_][A-Za-z0-9_]*          (at most 64 characters)
    number  := decimal, float or scientific literal, finite, |value| <= 1e9

A repeated channel has its coefficients summed; numbers without a channel form the constant.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from numbers import Real

MAX_LENGTH = 500
MAX_CHANNELS = 16
MAX_NAME_LENGTH = 64
MAX_COEFFICIENT = 1e9

_TOKEN = re.compile(
    r"(?P<space>\s+)"
    r"|(?P<number>(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)"
    r"|(?P<name>[A-Za-z_][A-Za-z0-9_]*)"
    r"|(?P<op>[-+*])",
    re.ASCII,
)


#: One line of grammar, ending every expression error.
GRAMMAR = ("A signal is a sum of channels with optional factors, e.g. sensor1 - sensor2 or "
           "0.5*sensor1 + 2")


class ExpressionError(ValueError):
    """The expression text is not a valid signal expression.

    ``problem`` says what is wrong in the integrator's words; ``column`` is where (counted from
    1, as an editor counts; one past the end for "the text ends too early") and ``length`` how
    many characters the problem spans (at least 1). ``message`` (also ``str(error)``) is the
    problem, its column and the one line of :data:`GRAMMAR`; :meth:`caret` draws the text with
    a caret line under the problem. ``position`` is ``column - 1`` (the offset in the text).
    """

    def __init__(self, problem: str, position: int, *, length: int = 1, text: str = "") -> None:
        self.problem = problem
        self.position = position
        self.column = position + 1
        self.length = max(1, length)
        self.text = text
        self.grammar = GRAMMAR
        self.message = f"{problem} (column {self.column}). {GRAMMAR}"
        super().__init__(self.message)

    def caret(self, indent: str = "  ") -> str:
        """The expression and, under it, ``^`` under the problem (monospace)."""
        line = self.text.replace("\t", " ").replace("\n", " ")
        return f"{indent}{line}\n{indent}{' ' * self.position}{'^' * self.length}"


class ReadingsError(ValueError):
    """The channel readings do not fit the expression.

    ``channel`` names the offending channel, or is None when the problem is the result.
    """

    def __init__(self, channel: str | None, message: str) -> None:
        super().__init__(message)
        self.channel = channel
        self.message = message


@dataclass(frozen=True)
class SignalExpression:
    """``signal = sum(coefficient * reading[channel]) + constant``.

    ``terms`` holds one (channel, coefficient) pair per distinct channel, in order of first
    appearance in the text; coefficients are non-zero. Build it with :func:`parse_expression`.
    """

    terms: tuple[tuple[str, float], ...]
    constant: float = 0.0

    @property
    def channels(self) -> tuple[str, ...]:
        """The channels the expression reads, sorted and unique."""
        return tuple(sorted({name for name, _ in self.terms}))

    def evaluate(self, readings: Mapping[str, float]) -> float:
        """The signal for one reading of every channel (exactly the expression's channels)."""
        reads = ", ".join(self.channels)
        for name in self.channels:
            if name not in readings:
                raise ReadingsError(name, f"missing channel '{name}' (this mapping reads {reads})")
        known = set(self.channels)
        for key in readings:
            if key not in known:
                raise ReadingsError(
                    str(key), f"unknown channel '{key}' (this mapping reads {reads})"
                )
        total = self.constant
        for name, coefficient in self.terms:
            total += coefficient * _finite_reading(name, readings[name])
        if not math.isfinite(total):
            raise ReadingsError(None, "the signal is not finite")
        return total

    def canonical(self) -> str:
        """Normalised text of the expression; ``parse_expression(e.canonical()) == e``."""
        parts: list[str] = []
        for name, coefficient in self.terms:
            magnitude = abs(coefficient)
            body = name if magnitude == 1.0 else f"{_format_number(magnitude)}*{name}"
            parts.append(_signed(body, coefficient < 0, first=not parts))
        if self.constant != 0.0:
            body = _format_number(abs(self.constant))
            parts.append(_signed(body, self.constant < 0, first=not parts))
        return "".join(parts)


def parse_expression(text: str) -> SignalExpression:
    """Parse expression text into a :class:`SignalExpression`; raise :class:`ExpressionError`."""
    if len(text) > MAX_LENGTH:
        raise ExpressionError(f"The signal is longer than {MAX_LENGTH} characters",
                              MAX_LENGTH, text=text)
    if not text.strip():
        raise ExpressionError("The signal is empty: name at least one channel", 0, text=text)
    return _Parser(text, _tokenise(text)).parse()


def _tokenise(text: str) -> list[tuple[str, str, int]]:
    """(kind, text, position) tokens; kinds are 'number', 'name' and 'op'."""
    tokens: list[tuple[str, str, int]] = []
    position = 0
    while position < len(text):
        match = _TOKEN.match(text, position)
        if match is None:
            raise _bad_character(text, position, tokens)
        kind = match.lastgroup
        assert kind is not None
        if kind != "space":
            tokens.append((kind, match.group(), position))
        position = match.end()
    return tokens


#: Words taken for an operator between two terms (besides any single letter: "2 x force").
_OPERATOR_WORDS = frozenset({"times", "mal", "fois", "by", "plus", "minus", "and"})


class _Parser:
    """Recursive-descent parser over the token list; accumulates coefficients per channel."""

    def __init__(self, text: str, tokens: list[tuple[str, str, int]]) -> None:
        self.text = text
        self.tokens = tokens
        self.index = 0
        self.coefficients: dict[str, list[float]] = {}  # name -> [sum, sum of |c|, position]
        self.constant = 0.0

    def parse(self) -> SignalExpression:
        sign = self._sign(optional=True)
        self._term(sign)
        while self.index < len(self.tokens):
            token = self.tokens[self.index]
            if not (token[0] == "op" and token[1] in "+-"):
                raise self._missing_operator()
            sign = self._sign(optional=False)
            self._term(sign)
        return self._result()

    def _peek(self) -> tuple[str, str, int] | None:
        return self.tokens[self.index] if self.index < len(self.tokens) else None

    def _error(self, problem: str, position: int, length: int = 1) -> ExpressionError:
        return ExpressionError(problem, position, length=length, text=self.text)

    def _unexpected(self, expected: str = "a channel or a number") -> ExpressionError:
        """What was found where ``expected`` should have come."""
        token = self._peek()
        before = self.tokens[self.index - 1] if self.index else None
        if token is None:
            after = f" after '{before[1]}'" if before else ""
            return self._error(f"The signal ends too early{after}: {expected} must follow",
                               len(self.text))
        kind, word, at = token
        if word == "*" and before is not None and before[1] == "*":
            return self._error("Powers (**) are not available: the signal is linear in its "
                               "channels", before[2], 2)
        if kind == "op" and before is not None and before[0] == "op":
            return self._error(f"'{word}' right after '{before[1]}': write one operator "
                               f"between two terms, then {expected}", at)
        return self._error(f"'{word}' where {expected} should be", at, len(word))

    def _missing_operator(self) -> ExpressionError:
        """Two terms with nothing between them (``sensor1 sensor2``, ``2 x force``)."""
        kind, word, at = self.tokens[self.index]
        last = self.tokens[self.index - 1]
        if (kind == "name" and last[0] == "name" and self.index >= 2
                and self.tokens[self.index - 2][0] == "number"
                and (len(last[1]) == 1 or last[1].lower() in _OPERATOR_WORDS)):
            # "2 x force": the word between a number and a channel is taken for an operator
            number = self.tokens[self.index - 2][1]
            return self._error(
                f"'{last[1]}' is not an operator: between {number} and {word} write +, - or * "
                f"(e.g. {number}*{word})", last[2], len(last[1]))
        if kind == "op":  # "*" after a complete term: sensor1*2*3, 2*sensor1*3
            return self._error("A channel takes one factor only: '*' after a complete term "
                               "(e.g. 6*sensor1, not 2*sensor1*3)", at)
        return self._error(f"Missing operator between {last[1]} and {word}: write +, - or * "
                           f"(e.g. {last[1]} - {word})", at, len(word))

    def _sign(self, *, optional: bool) -> float:
        token = self._peek()
        if token is not None and token[0] == "op" and token[1] in "+-":
            self.index += 1
            return -1.0 if token[1] == "-" else 1.0
        if optional:
            return 1.0
        raise self._unexpected()

    def _is_star(self) -> bool:
        token = self._peek()
        return token is not None and token[1] == "*"

    def _take(self, kind: str, expected: str) -> tuple[str, str, int]:
        token = self._peek()
        if token is None or token[0] != kind:
            if token is not None and token[0] == "name" and kind == "number":
                raise self._error(f"Two channels cannot be multiplied ('{token[1]}' after "
                                  "'*'): a factor is a number, e.g. 0.5*sensor1",
                                  token[2], len(token[1]))
            raise self._unexpected(expected)
        self.index += 1
        return token

    def _term(self, sign: float) -> None:
        token = self._peek()
        if token is not None and token[0] == "number":
            value = self._number(self._take("number", "a number"))
            if self._is_star():
                self.index += 1
                self._add_channel(self._take("name", "a channel (a factor multiplies a "
                                             "channel, e.g. 2*sensor1)"), sign * value)
            elif (following := self._peek()) is not None and following[0] == "name":
                self._add_channel(self._take("name", "a channel"), sign * value)
            else:
                self.constant += sign * value
                self._check_size(self.constant, token[2], len(token[1]))
        elif token is not None and token[0] == "name":
            name = self._take("name", "a channel")
            value = 1.0
            if self._is_star():
                self.index += 1
                value = self._number(self._take("number", "a number (the factor, e.g. "
                                                "sensor1*0.5)"))
            self._add_channel(name, sign * value)
        else:
            raise self._unexpected()

    def _number(self, token: tuple[str, str, int]) -> float:
        value = float(token[1])
        if not math.isfinite(value):
            raise self._error(f"The number '{token[1]}' is not finite", token[2], len(token[1]))
        self._check_size(value, token[2], len(token[1]))
        return value

    def _check_size(self, value: float, position: int, length: int = 1) -> None:
        if abs(value) > MAX_COEFFICIENT:
            raise self._error(f"The number {value:g} is larger than {MAX_COEFFICIENT:g}",
                              position, length)

    def _add_channel(self, token: tuple[str, str, int], coefficient: float) -> None:
        _, name, position = token
        if len(name) > MAX_NAME_LENGTH:
            raise self._error(f"The channel name is longer than {MAX_NAME_LENGTH} characters",
                              position, len(name))
        entry = self.coefficients.get(name)
        if entry is None:
            if len(self.coefficients) == MAX_CHANNELS:
                raise self._error(f"More than {MAX_CHANNELS} channels: {name} is the "
                                  f"{MAX_CHANNELS + 1}th", position, len(name))
            self.coefficients[name] = [coefficient, abs(coefficient), float(position)]
        else:
            entry[0] += coefficient
            entry[1] += abs(coefficient)
            if abs(entry[0]) > MAX_COEFFICIENT:
                raise self._error(f"The factors of {name} add up to {entry[0]:g}, more than "
                                  f"{MAX_COEFFICIENT:g}", position, len(name))

    def _result(self) -> SignalExpression:
        if not self.coefficients:
            stripped = self.text.strip()
            raise self._error("Name at least one channel: numbers alone never change",
                              self.text.index(stripped[0]), len(stripped))
        terms = []
        for name, (total, magnitude, position) in self.coefficients.items():
            if abs(total) <= 1e-12 * magnitude:
                raise self._error(f"{name} cancels out (its factors add up to 0)",
                                  int(position), len(name))
            terms.append((name, total))
        return SignalExpression(terms=tuple(terms), constant=self.constant)


def _bad_character(text: str, position: int,
                   tokens: list[tuple[str, str, int]]) -> ExpressionError:
    """A character no token starts with, in words: functions, parentheses and division are
    named as what they are, and what is available instead."""
    char = text[position]
    last = tokens[-1] if tokens else None
    if (char == "(" and last is not None and last[0] == "name"
            and not text[last[2] + len(last[1]):position].strip()):
        return ExpressionError(
            f"Functions such as {last[1]}(…) are not available: only channels, numbers, "
            "+, - and * (a number times a channel)", last[2], length=position - last[2] + 1,
            text=text)
    if char in "()":
        return ExpressionError(
            "Parentheses are not available: multiply each channel out, e.g. "
            "0.5*sensor1 - 0.5*sensor2 for 0.5*(sensor1 - sensor2)", position, text=text)
    if char == "/":
        return ExpressionError("Division is not available: write the factor, e.g. "
                               "0.5*sensor1 for sensor1/2", position, text=text)
    if char.isalnum() or char in ".":
        return ExpressionError(
            f"'{char}' cannot be part of a channel name: use letters A-Z and a-z, digits and _",
            position, text=text)
    if char == "^":
        return ExpressionError("Powers are not available: the signal is linear in its channels",
                               position, text=text)
    return ExpressionError(
        f"'{char}' is not available: only channels, numbers, +, - and *", position, text=text)


def _finite_reading(name: str, value: object) -> float:
    """The reading as a float, or ReadingsError when it is not a finite real number."""
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ReadingsError(name, f"channel '{name}' is not a number (got {value!r})")
    try:
        number = float(value)
    except OverflowError:
        number = math.inf
    if not math.isfinite(number):
        raise ReadingsError(name, f"channel '{name}' is not a finite number (got {value!r})")
    return number


def _format_number(value: float) -> str:
    """Shortest text that parses back to exactly ``value`` (integers without '.0')."""
    if value.is_integer() and abs(value) < 1e15:
        return str(int(value))
    return repr(value)


def _signed(body: str, negative: bool, *, first: bool) -> str:
    if first:
        return f"-{body}" if negative else body
    return f" - {body}" if negative else f" + {body}"
