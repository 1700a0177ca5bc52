"""Tests of the signal expression parser and evaluator."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from changecal.method.expression import (
    GRAMMAR,
    ExpressionError,
    ReadingsError,
    SignalExpression,
    parse_expression,
)

GOOD = [
    ("sensor1", (("sensor1", 1.0),), 0.0),
    ("sensor1 - sensor2", (("sensor1", 1.0), ("sensor2", -1.0)), 0.0),
    ("  -sensor1+sensor2  ", (("sensor1", -1.0), ("sensor2", 1.0)), 0.0),
    ("0.5*sensor1 + 0.5*sensor2 + 3", (("sensor1", 0.5), ("sensor2", 0.5)), 3.0),
    ("2 sensor1", (("sensor1", 2.0),), 0.0),
    ("2sensor1", (("sensor1", 2.0),), 0.0),
    ("sensor1*2.5e-1", (("sensor1", 0.25),), 0.0),
    (".5*a - 1E3", (("a", 0.5),), -1000.0),
    ("a + a + b", (("a", 2.0), ("b", 1.0)), 0.0),
    ("a - 0.5*a", (("a", 0.5),), 0.0),
    ("1 + a + 2", (("a", 1.0),), 3.0),
    ("_x9", (("_x9", 1.0),), 0.0),
    ("a\t-\nb", (("a", 1.0), ("b", -1.0)), 0.0),
    ("1e9*a - 1e9", (("a", 1e9),), -1e9),
]


@pytest.mark.parametrize(("text", "terms", "constant"), GOOD)
def test_parse_good(text, terms, constant):
    assert parse_expression(text) == SignalExpression(terms=terms, constant=constant)


# (text, words of the message, column counted from 1, characters the caret spans)
BAD = [
    ("", "The signal is empty: name at least one channel", 1, 1),
    ("   ", "The signal is empty", 1, 1),
    ("a" * 501, "longer than 500 characters", 501, 1),
    ("3", "Name at least one channel", 1, 1),
    ("  1 + 2", "Name at least one channel", 3, 5),
    # an unknown word between two terms is blamed, not the term after it
    ("2 x force", "'x' is not an operator: between 2 and force write +, - or * (e.g. 2*force)",
     3, 1),
    ("2 times force", "'times' is not an operator", 3, 5),
    ("sensor1 sensor2", "Missing operator between sensor1 and sensor2", 9, 7),
    ("2 sensor1 sensor2", "Missing operator between sensor1 and sensor2", 11, 7),
    # functions, parentheses, division, powers: named, with what is available instead
    ("abs(force)", "Functions such as abs(…) are not available: only channels, numbers, +, - "
     "and *", 1, 4),
    ("abs (force)", "Functions such as abs(…) are not available", 1, 5),
    ("__import__('os')", "Functions such as __import__(…) are not available", 1, 11),
    ("(sensor1)", "Parentheses are not available: multiply each channel out", 1, 1),
    ("sensor1 - (sensor2)", "Parentheses are not available", 11, 1),
    ("sensor1 / 2", "Division is not available: write the factor, e.g. 0.5*sensor1", 9, 1),
    ("sensor1 ** 2", "Powers (**) are not available", 9, 2),
    ("sensor1 ^ 2", "Powers are not available", 9, 1),
    ("sensor1 * sensor2", "Two channels cannot be multiplied ('sensor2' after '*')", 11, 7),
    ("os.system", "'.' cannot be part of a channel name", 3, 1),
    ("sensör", "'ö' cannot be part of a channel name", 5, 1),
    ("१*a", "'१' cannot be part of a channel name", 1, 1),
    ("sensor1 = 2", "'=' is not available: only channels, numbers, +, - and *", 9, 1),
    ("sensor1 +", "The signal ends too early after '+': a channel or a number must follow",
     10, 1),
    ("sensor1 - - sensor2", "'-' right after '-': write one operator between two terms", 11, 1),
    ("2 * 3", "'3' where a channel (a factor multiplies a channel", 5, 1),
    ("sensor1 * 2 * 3", "A channel takes one factor only", 13, 1),
    ("2 * sensor1 * 3", "A channel takes one factor only", 13, 1),
    ("sensor1 - sensor1", "sensor1 cancels out (its factors add up to 0)", 1, 7),
    ("b + 0.1*a + 0.2*a - 0.3*a", "a cancels out", 9, 1),
    ("0*a + b", "a cancels out", 3, 1),
    ("1e999*a", "The number '1e999' is not finite", 1, 5),
    ("2e9*a", "The number 2e+09 is larger than 1e+09", 1, 3),
    ("a + 1e10", "larger than 1e+09", 5, 4),
    ("6e8*a + 6e8*a", "The factors of a add up to 1.2e+09, more than 1e+09", 13, 1),
    ("a" * 65, "The channel name is longer than 64 characters", 1, 65),
    ("c0 + c1 + c2 + c3 + c4 + c5 + c6 + c7 + c8 + c9 + ca + cb + cc + cd + ce + cf + cg",
     "More than 16 channels: cg is the 17th", 81, 2),
]


@pytest.mark.parametrize(("text", "message", "column", "length"), BAD)
def test_parse_bad(text, message, column, length):
    with pytest.raises(ExpressionError) as info:
        parse_expression(text)
    error = info.value
    assert message in error.problem
    assert error.column == column and error.position == column - 1
    assert error.length == length
    assert error.message == str(error)
    assert str(error) == f"{error.problem} (column {column}). {GRAMMAR}"


def test_every_message_ends_with_the_grammar_in_one_line():
    assert GRAMMAR == ("A signal is a sum of channels with optional factors, e.g. sensor1 - "
                       "sensor2 or 0.5*sensor1 + 2")
    assert "\n" not in GRAMMAR
    for text, *_ in BAD:
        with pytest.raises(ExpressionError) as info:
            parse_expression(text)
        assert str(info.value).endswith(GRAMMAR) and "\n" not in str(info.value)
        assert "position" not in str(info.value)  # columns, counted from 1


def test_the_caret_stands_under_the_problem():
    with pytest.raises(ExpressionError) as info:
        parse_expression("2 x force")
    assert info.value.caret() == "  2 x force\n    ^"
    with pytest.raises(ExpressionError) as info:
        parse_expression("abs(force)")
    assert info.value.caret(indent="") == "abs(force)\n^^^^"
    with pytest.raises(ExpressionError) as info:
        parse_expression("force +")
    assert info.value.caret(indent="") == "force +\n       ^"  # one past the end
    with pytest.raises(ExpressionError) as info:
        parse_expression("a\t* b")  # a tab counts as one column
    assert info.value.caret(indent="").splitlines() == ["a * b", "    ^"]


names = st.from_regex(r"[A-Za-z_][A-Za-z0-9_]{0,12}", fullmatch=True)
coefficients = st.floats(min_value=-1e9, max_value=1e9, allow_nan=False).filter(lambda c: c != 0)
expressions = st.builds(
    lambda channels, coefs, constant: SignalExpression(
        terms=tuple(zip(channels, coefs, strict=False)), constant=constant
    ),
    st.lists(names, min_size=1, max_size=16, unique=True),
    st.lists(coefficients, min_size=16, max_size=16),
    st.floats(min_value=-1e9, max_value=1e9, allow_nan=False),
).filter(lambda e: len(e.canonical()) <= 500)  # longer text is refused by the parser


@settings(max_examples=200, deadline=None)
@given(expressions)
def test_canonical_round_trip(expression):
    assert parse_expression(expression.canonical()) == expression


@settings(max_examples=200, deadline=None)
@given(st.text(alphabet="ab1 .+-*/()e_\t", max_size=30))
def test_parse_arbitrary_text_returns_or_raises_expression_error(text):
    try:
        expression = parse_expression(text)
    except ExpressionError as error:
        assert 1 <= error.column <= len(text) + 1
        assert error.column + error.length <= max(len(text), 1) + 2
    else:
        assert parse_expression(expression.canonical()) == expression


def test_canonical_examples():
    assert parse_expression("sensor1-sensor2").canonical() == "sensor1 - sensor2"
    assert parse_expression("sensor1*0.5+3+sensor2*.5").canonical() == (
        "0.5*sensor1 + 0.5*sensor2 + 3"
    )
    assert parse_expression("-2*a - 1e-5").canonical() == "-2*a - 1e-05"


def test_channels_sorted_unique():
    assert parse_expression("zeta - alpha + zeta*3").channels == ("alpha", "zeta")


def test_evaluate():
    expression = parse_expression("0.5*sensor1 + 0.5*sensor2 + 3")
    assert expression.evaluate({"sensor1": 1.0, "sensor2": 3}) == 5.0
    assert expression.evaluate({"sensor1": np.float32(2.0), "sensor2": np.int64(0)}) == 4.0


EVALUATE_ERRORS = [
    ({"sensor1": 1.0}, "sensor2",
     "missing channel 'sensor2' (this mapping reads sensor1, sensor2)"),
    ({"sensor1": 1.0, "sensor2": 1.0, "x": 1.0}, "x",
     "unknown channel 'x' (this mapping reads sensor1, sensor2)"),
    ({"sensor1": math.nan, "sensor2": 1.0}, "sensor1", "not a finite number"),
    ({"sensor1": 1.0, "sensor2": -math.inf}, "sensor2", "not a finite number"),
    ({"sensor1": True, "sensor2": 1.0}, "sensor1", "not a number"),
    ({"sensor1": "1.0", "sensor2": 1.0}, "sensor1", "not a number"),
    ({"sensor1": None, "sensor2": 1.0}, "sensor1", "not a number"),
    ({"sensor1": 10**400, "sensor2": 1.0}, "sensor1", "not a finite number"),
    ({"sensor1": 1e308, "sensor2": -1e308}, None, "the signal is not finite"),
]


@pytest.mark.parametrize(("readings", "channel", "message"), EVALUATE_ERRORS)
def test_evaluate_errors(readings, channel, message):
    with pytest.raises(ReadingsError) as info:
        parse_expression("sensor1 - sensor2").evaluate(readings)
    assert info.value.channel == channel
    assert message in info.value.message
    assert str(info.value) == info.value.message
