"""The console's bus: what it folds from zenoh keeps being folded whatever one message holds."""

from __future__ import annotations

import pytest
import zenoh

from mission_planner.console.bus import ConsoleBus
from mission_planner.console.model import ConsoleModel
from protocol.zenoh_config import zenoh_config
from tests.service.fakes import estimate_payload
from tests.support.net import free_port, wait_for

pytestmark = pytest.mark.io


def test_the_bus_goes_on_folding_after_a_message_it_cannot_show(monkeypatch):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    model = ConsoleModel()
    fold_estimate = model.fold_estimate

    def failing_for_auv2(estimate):
        if estimate.target == "auv2":
            raise RuntimeError("a fault of the model's on one message")
        fold_estimate(estimate)

    monkeypatch.setattr(model, "fold_estimate", failing_for_auv2)
    with ConsoleBus(model, namespace="auvloc", mode="peer", listen=[endpoint]) as bus:
        assert wait_for(lambda: bus.connected, timeout_s=20.0)
        with zenoh.open(zenoh_config(mode="client", connect=[endpoint])) as session:
            for target in ("auv1", "auv2", "auv3"):
                key, payload = estimate_payload(target, 10.0, 20.0)
                session.put(key, payload)
            # A payload that once raised past the bus's decoding and ended its thread.
            session.put(
                "auvloc/targets/auv4/estimate", b'{"schema": 1, "time": ' + b"1" * 5000 + b"}"
            )
            key, payload = estimate_payload("auv5", 10.0, 20.0)
            session.put(key, payload)
            shown = lambda: [target.id for target in model.frame().targets]  # noqa: E731
            assert wait_for(lambda: "auv5" in shown(), timeout_s=20.0), shown()
    assert shown() == ["auv1", "auv3", "auv5"]
    assert bus.rejected.counts().by_cause == {"not_json": 1}
