"""The ``--json`` output of every command: JSON that any parser reads.

JSON has no NaN or Infinity, so a number that is not finite is written as ``null`` with a
``{key}_reason`` string beside it (a list holding one gets the reason for the whole list). The
commands pass the reasons they know (``error_before``: no estimate in the window, ...); any other
says which value it was.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any

__all__ = ["json_document", "without_reasons"]


def _clean(value: Any, key: str, reasons: Mapping[str, str]) -> tuple[Any, str | None]:
    """(the value with non-finite floats as None, the reason if any was replaced)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None, reasons.get(key, f"not a finite number ({value})")
    if isinstance(value, Mapping):
        return _clean_mapping(value, reasons), None
    if isinstance(value, list | tuple):
        cleaned = [_clean(item, key, reasons) for item in value]
        reason = next((why for _, why in cleaned if why is not None), None)
        return [item for item, _ in cleaned], reason
    return value, None


def _clean_mapping(document: Mapping[str, Any], reasons: Mapping[str, str]) -> dict[str, Any]:
    result: dict[str, Any] = {}
    for key, value in document.items():
        cleaned, reason = _clean(value, key, reasons)
        result[key] = cleaned
        if reason is not None:
            result[f"{key}_reason"] = reason
    return result


def json_document(document: Mapping[str, Any], reasons: Mapping[str, str] | None = None) -> str:
    """``document`` as one line of JSON, each non-finite number null with its reason beside it;
    ``reasons`` maps a key to why its value can be undefined."""
    return json.dumps(_clean_mapping(document, reasons or {}), allow_nan=False)


def without_reasons(document: Mapping[str, Any]) -> dict[str, Any]:
    """``document`` (one JSON object, as read) without the ``{key}_reason`` strings beside its
    null ``key`` values: what a model of the output without them validates."""
    return {
        key: value
        for key, value in document.items()
        if not (
            key.endswith("_reason")
            and key.removesuffix("_reason") in document
            and document[key.removesuffix("_reason")] is None
        )
    }
