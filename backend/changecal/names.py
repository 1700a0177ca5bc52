"""User-given names (a mapping's name, cell and task frame, an API token's name): what they
may contain, how they are stored, and when two of them are look-alikes.

- Refused anywhere in a name: control characters (C0, DEL, C1), the line and paragraph
  separators, and the bidirectional controls (embeddings, overrides, isolates and the marks):
  they reorder or break how a name is shown, so a name could show as another one.
- Refused as a whole name: one of only spaces and invisible characters (zero-width space and
  joiners, word joiner, soft hyphen, variation selectors, Hangul fillers, tags, ...).
- Stored: stripped of surrounding whitespace, in Unicode NFC. NFC only unifies encodings of
  the same text (``e`` + combining acute is ``é``); it never changes what a name looks like.
  NFKC would (``m²`` → ``m2``, ``ﬁ`` → ``fi``, full-width letters → ASCII), so it is used
  only for comparing.
- Look-alikes: the key of a name is its NFKC form casefolded (NFKC again), without invisible
  characters and format characters, with runs of whitespace as one space. Two names with one
  key read as the same name (``Distance``, ``distance``, ``Ｄｉｓｔａｎｃｅ``, ``Dis\\u200btance``,
  ``Distance  `` with two spaces inside: the browser app collapses them). What this does not
  catch: letters of other scripts that look alike (Cyrillic ``а`` for Latin ``a``); that needs
  the Unicode confusables table (UTS #39), which is not used here.

The JSON schema's ``pattern`` says the same as :func:`clean` for every character of the Basic
Multilingual Plane (an ECMA-262 pattern cannot name astral characters portably): a name of only
astral invisible characters (tags, supplementary variation selectors) matches the pattern and is
still refused.
"""

from __future__ import annotations

import unicodedata
from collections.abc import Iterable

MAX_LENGTH = 200

# (first, last) code points
_CONTROLS = ((0x00, 0x1F), (0x7F, 0x9F), (0x2028, 0x2029))
_BIDI = ((0x061C, 0x061C), (0x200E, 0x200F), (0x202A, 0x202E), (0x2066, 0x2069))
_INVISIBLE = (
    (0x00AD, 0x00AD),  # soft hyphen
    (0x034F, 0x034F),  # combining grapheme joiner
    (0x115F, 0x1160),  # Hangul choseong / jungseong fillers
    (0x17B4, 0x17B5),  # Khmer inherent vowels
    (0x180B, 0x180F),  # Mongolian variation selectors and vowel separator
    (0x200B, 0x200D),  # zero-width space, non-joiner, joiner
    (0x2060, 0x2064),  # word joiner, invisible operators
    (0x206A, 0x206F),  # deprecated format characters
    (0x2800, 0x2800),  # braille pattern blank
    (0x3164, 0x3164),  # Hangul filler
    (0xFE00, 0xFE0F),  # variation selectors
    (0xFEFF, 0xFEFF),  # zero-width no-break space (BOM)
    (0xFFA0, 0xFFA0),  # half-width Hangul filler
    (0xFFF9, 0xFFFB),  # interlinear annotation controls
)
_INVISIBLE_ASTRAL = (
    (0x1BCA0, 0x1BCA3),  # shorthand format controls
    (0x1D173, 0x1D17A),  # musical symbol format controls
    (0xE0000, 0xE007F),  # tags
    (0xE0100, 0xE01EF),  # variation selectors supplement
)


def _class(ranges: Iterable[tuple[int, int]]) -> str:
    def esc(cp: int) -> str:
        return f"\\x{cp:02x}" if cp < 0x100 else f"\\u{cp:04x}"

    return "".join(esc(a) if a == b else f"{esc(a)}-{esc(b)}" for a, b in ranges)


def _set(*groups: tuple[tuple[int, int], ...]) -> frozenset[str]:
    return frozenset(chr(cp) for group in groups for a, b in group for cp in range(a, b + 1))


_CONTROL_SET = _set(_CONTROLS)
_BIDI_SET = _set(_BIDI)
_INVISIBLE_SET = _set(_INVISIBLE, _INVISIBLE_ASTRAL)


def pattern(also_refused: str = "") -> str:
    """The JSON schema pattern of a name: no refused character anywhere, and one character that
    is neither a space nor invisible. ``also_refused`` adds characters (a cell's ``/``)."""
    bad = _class(_CONTROLS) + _class(_BIDI) + also_refused
    return f"^[^{bad}]*[^\\s{bad}{_class(_INVISIBLE)}][^{bad}]*$"


NAME_PATTERN = pattern()


def _describe(ch: str) -> str:
    return f"U+{ord(ch):04X} {unicodedata.name(ch, '(unnamed)')}"


def invisible(ch: str) -> bool:
    return ch in _INVISIBLE_SET or ch in _BIDI_SET or unicodedata.category(ch) == "Cf"


def normal(value: str) -> str:
    """A name as it is stored and looked up: without surrounding whitespace, in NFC."""
    return unicodedata.normalize("NFC", value.strip())


def clean(value: str, *, also_refused: str = "") -> str:
    """The name as stored (stripped, NFC), or ValueError saying what is wrong with it."""
    for i, ch in enumerate(value):
        if ch in _CONTROL_SET:
            raise ValueError(f"must not contain control characters ({_describe(ch)} at "
                             f"position {i})")
        if ch in _BIDI_SET:
            raise ValueError(f"must not contain bidirectional control characters "
                             f"({_describe(ch)} at position {i}): they change the order in "
                             "which a name is shown")
        if ch in also_refused:
            raise ValueError(f"must not contain {ch!r}")
    name = normal(value)
    if not any(not ch.isspace() and ch not in _INVISIBLE_SET for ch in name):
        raise ValueError("must not be blank: it has no visible character (only spaces or "
                         "invisible characters such as U+200B ZERO WIDTH SPACE)")
    if len(name) > MAX_LENGTH:
        raise ValueError(f"must be at most {MAX_LENGTH} characters in Unicode NFC, got "
                         f"{len(name)}")
    return name


def key(name: str) -> str:
    """What a name reads as: two names with one key are look-alikes."""
    folded = unicodedata.normalize("NFKC", unicodedata.normalize("NFKC", name).casefold())
    visible = "".join(ch for ch in folded if not invisible(ch))
    return " ".join(visible.split())


def lookalike(name: str, existing: Iterable[str]) -> str | None:
    """The first of ``existing`` that reads as ``name`` but is not spelt exactly like it."""
    k = key(name)
    for other in existing:
        if other != name and key(other) == k:
            return other
    return None
