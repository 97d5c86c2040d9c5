"""--json documents: non-finite numbers become null with the reason beside them."""

import json
import math

from protocol.jsonout import json_document


def test_non_finite_numbers_are_null_with_their_reason_beside_them():
    document = {
        "error_before": math.nan,
        "objective": -math.inf,
        "bounds": [1.0, math.inf],
        "per_target": {"auv1": {"error_before": math.nan, "crlb": 0.5}},
        "count": 3,
    }
    text = json_document(document, {"error_before": "no estimate in 30-60 s"})
    back = json.loads(text, parse_constant=lambda constant: (_ for _ in ()).throw(ValueError()))
    assert back == {
        "error_before": None,
        "error_before_reason": "no estimate in 30-60 s",
        "objective": None,
        "objective_reason": "not a finite number (-inf)",
        "bounds": [1.0, None],
        "bounds_reason": "not a finite number (inf)",
        "per_target": {
            "auv1": {
                "error_before": None,
                "error_before_reason": "no estimate in 30-60 s",
                "crlb": 0.5,
            }
        },
        "count": 3,
    }


def test_finite_documents_are_unchanged():
    document = {"a": 1.5, "b": [1, 2], "c": {"d": "x"}, "e": None, "f": True}
    assert json.loads(json_document(document)) == document
