"""The console's page over a shift, against the console's app in-process (no daemon, no bus):
the plans folded into its model as the daemon would publish them."""

from __future__ import annotations

import pytest

from mission_planner.console.model import ConsoleModel
from protocol.messages import FormationPlan, SlotAssignment, TargetBound
from tests.console.app import serving
from tests.support.browser import chromium_missing, chromium_page
from tests.support.net import wait_for

pytestmark = [
    pytest.mark.io,
    pytest.mark.browser,
    pytest.mark.timeout(120),
    pytest.mark.skipif(chromium_missing() is not None, reason=str(chromium_missing())),
]

KEPT = 200  # the plans the console keeps (ConsoleModel's plan_entries)


def drift_plan(index: int) -> FormationPlan:
    return FormationPlan(
        plan_id=f"{index:012x}",
        time=3.0 * index,
        objective=7.0,
        objective_before=6.9,
        method="global",
        reason="drift: F can gain 0.2",
        slots=[
            SlotAssignment(vessel="asv1", east=10.0, north=float(index), lat=47, lon=8, travel=1.0)
        ],
        targets=[TargetBound(id="auv1", east=1.0, north=2.0, depth=50.0, crlb_rmse=0.7)],
    )


def test_the_plan_history_of_an_open_page_keeps_what_the_console_keeps():
    # The explorer's shift at --speed 10: a drift replan every 3 s of wall, and after 31 minutes
    # the open page had 417 rows (a page opened then had 200), each new plan redrawing them all.
    model = ConsoleModel(plan_entries=KEPT)
    for index in range(KEPT - 20):
        model.fold_plan(drift_plan(index))
    with serving(model) as url, chromium_page() as page:
        page.goto(url)
        rows = "#plans tbody tr"
        assert wait_for(lambda: page.locator(rows).count() == KEPT - 20, timeout_s=10.0)
        for index in range(KEPT - 20, KEPT + 100):
            model.fold_plan(drift_plan(index))
        newest = f"#plans tbody tr[data-plan='{KEPT + 99:012x}']"
        page.wait_for_selector(newest, timeout=10_000)
        assert page.locator(rows).count() == KEPT
        assert page.locator(f"#plans tbody tr[data-plan='{99:012x}']").count() == 0
