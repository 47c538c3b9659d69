"""JSON from the network, parsed only after its size and nesting depth are checked.

``json.loads`` recurses once per nesting level: a 4 kB payload of ``[[[[...`` raises
RecursionError deep inside the parser (and the caller's error handling may never see
it). :func:`loads_limited` counts the depth in one linear scan first. The other way,
:func:`dumps_strict` encodes what the cell sends without NaN (strict JSON).
"""

from __future__ import annotations

import json
import math

MAX_DEPTH = 32


class PayloadError(ValueError):
    """A payload refused before or while parsing (too large, too deep, not JSON)."""


def check_depth(text: str, max_depth: int = MAX_DEPTH) -> None:
    """PayloadError if brackets outside strings nest deeper than ``max_depth``."""
    depth = 0
    in_string = escaped = False
    for ch in text:
        if in_string:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                in_string = False
        elif ch == '"':
            in_string = True
        elif ch in "[{":
            depth += 1
            if depth > max_depth:
                raise PayloadError(f"nested deeper than {max_depth} levels")
        elif ch in "]}":
            depth -= 1


def loads_limited(raw: bytes, max_bytes: int, max_depth: int = MAX_DEPTH):
    """The decoded JSON of ``raw``; PayloadError if larger than ``max_bytes``, deeper than
    ``max_depth`` or not UTF-8 JSON."""
    if len(raw) > max_bytes:
        raise PayloadError(f"payload of {len(raw)} bytes is larger than {max_bytes}")
    try:
        text = raw.decode()
    except UnicodeDecodeError:
        raise PayloadError("payload is not UTF-8") from None
    check_depth(text, max_depth)
    try:
        return json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise PayloadError(f"payload is not JSON: {exc}") from None


def finite_or_none(x) -> float | None:
    """A number as a JSON-able float: None for a missing, non-numeric or non-finite value."""
    try:
        x = float(x)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def finite_only(x):
    """``x`` with every non-finite float (NaN, inf) replaced by None, for strict JSON."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {str(k): finite_only(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [finite_only(v) for v in x]
    return x


def dumps_strict(doc) -> bytes:
    """JSON for the network (RFC 8259: no NaN): non-finite floats become null; other
    objects their str()."""
    return json.dumps(finite_only(doc), allow_nan=False, default=str).encode()


def _finite_float(text: str) -> float | None:
    value = float(text)
    return value if math.isfinite(value) else None


def loads_finite(text: str | bytes):
    """``json.loads`` that reads no non-finite number: ``NaN``, ``Infinity`` and numbers
    beyond the float range (``1e999``) become None. What is parsed this way can always be
    encoded again as strict JSON (``allow_nan=False``), e.g. for a browser."""
    if isinstance(text, bytes):
        text = text.decode()
    return json.loads(text, parse_constant=lambda _name: None, parse_float=_finite_float)
