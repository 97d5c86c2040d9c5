"""The console's page against its app in-process (no daemon, no bus), what the daemon and the
simulator would publish folded into its model: the layout of a field-size fleet with lost
vessels at a laptop's and a desktop's window size, the preview's age, the plot's gaps, and a
restarted target's track."""

from __future__ import annotations

import re
import time

import pytest

from mission_planner.console.model import ConsoleModel
from protocol.geo import Datum, enu2geodetic
from protocol.messages import (
    FormationPlan,
    PlannerStatus,
    SlotAssignment,
    TargetBound,
    TargetEstimate,
    TargetStatus,
    VesselStatus,
)
from tests.console.app import serving
from tests.support.browser import chromium_missing, chromium_page
from tests.support.net import wait_for

pytestmark = [
    pytest.mark.io,
    pytest.mark.browser,
    pytest.mark.timeout(120),
    pytest.mark.skipif(chromium_missing() is not None, reason=str(chromium_missing())),
]

DATUM = Datum(47.0, 8.0)
# The explorer's shift: ten vessels in two rows across 500 m, six AUVs between them; asv3 and
# asv7 lost, each with the error the daemon reported for it.
SLOTS = {f"asv{i + 1}": (-250.0 + 120.0 * (i % 5), 250.0 if i < 5 else -150.0) for i in range(10)}
TARGETS = {f"auv{i + 1}": (-200.0 + 160.0 * (i % 3), 120.0 if i < 3 else -60.0) for i in range(6)}
LOST = {
    "asv3": "timeout: not done within the call's 10 s",
    "asv7": "system 7 signs with another key: 112 of its frames failed our signature check",
}


def formation(plan_id: str, slots: dict[str, tuple[float, float]], reason: str) -> FormationPlan:
    def slot(vessel: str, east: float, north: float) -> SlotAssignment:
        lat, lon = enu2geodetic(east, north, DATUM)
        return SlotAssignment(
            vessel=vessel, east=east, north=north, lat=float(lat), lon=float(lon), travel=40.0
        )

    return FormationPlan(
        plan_id=plan_id,
        time=6000.0,
        objective=7.321,
        objective_before=6.905,
        method="global",
        reason=reason,
        slots=[slot(vessel, *at) for vessel, at in slots.items()],
        targets=[
            TargetBound(id=t, east=e, north=n, depth=60.0, crlb_rmse=0.8)
            for t, (e, n) in TARGETS.items()
        ],
    )


def fleet_status(*, objective_now: float | None = 7.158, area=None) -> PlannerStatus:
    return PlannerStatus(
        time=time.time(),
        state="planning",
        objective_now=objective_now,
        datum=(DATUM.lat, DATUM.lon),
        area=area,
        vessels=[
            VesselStatus(
                vessel=vessel,
                online="lost" if vessel in LOST else "online",
                mode="AUTO",
                east=east + 1.5,
                north=north - 3.7,
                slot_east=east,
                slot_north=north,
                distance_to_slot=4.0,
                mission="last heard: on station" if vessel in LOST else "on station",
                last_error=LOST.get(vessel),
            )
            for vessel, (east, north) in SLOTS.items()
        ],
        targets=[
            TargetStatus(target=t, age_s=0.1, east=e, north=n, crlb_rmse=0.8, crlb_rmse_now=0.82)
            for t, (e, n) in TARGETS.items()
        ],
        plan=formation("7355287d291f", SLOTS, "drift: F can gain 0.335"),
        replans=101,
        uploads=977,
    )


def estimate(target: str, time_s: float, east: float, north: float) -> TargetEstimate:
    return TargetEstimate(
        target=target,
        time=time_s,
        east=east,
        north=north,
        depth=60.0,
        covariance=((0.25, 0.0), (0.0, 0.16)),
    )


class DryRuns:
    """The daemon's side of Re-place now: a dry run re-placing the eight online vessels 40 m
    north."""

    def replan(self, request, *, timeout_s=30.0):
        assert request.dry_run
        online = {v: (e, n + 40.0) for v, (e, n) in SLOTS.items() if v not in LOST}
        return formation("d281ebba35ad", online, "operator: console (dry run)")

    def control(self, control, request):
        raise AssertionError("not asked in this test")


GEOMETRY = """() => {
  const rect = (element) => {
    const b = element.getBoundingClientRect();
    return { left: b.left, top: b.top, right: b.right, bottom: b.bottom };
  };
  const box = document.getElementById('vessels').parentElement; // its scrolled box
  const inner = rect(box);
  inner.bottom = inner.top + box.clientHeight;
  return {
    viewport: { left: 0, top: 0, right: innerWidth, bottom: innerHeight },
    box: inner,
    rows: [...document.querySelectorAll('#vessels tbody tr')].map((r) => [r.dataset.id, rect(r)]),
    errors: [...document.querySelectorAll('#vessels tbody td.error')]
      .filter((td) => td.textContent).map((td) => [td.parentElement.dataset.id, td.title]),
    preview: rect(document.getElementById('preview-panel')),
    map: rect(document.getElementById('map')),
    overlays: Object.fromEntries(['map-tools', 'legend', 'north', 'scale', 'cursor']
      .map((id) => [id, rect(document.getElementById(id))])),
    labels: [...document.querySelectorAll('#layer-vessels text.label')]
      .map((t) => [t.textContent, rect(t)]),
  };
}"""


def inside(inner: dict, outer: dict) -> bool:
    return (
        inner["left"] >= outer["left"] - 0.5
        and inner["right"] <= outer["right"] + 0.5
        and inner["top"] >= outer["top"] - 0.5
        and inner["bottom"] <= outer["bottom"] + 0.5
    )


def overlap(a: dict, b: dict) -> bool:
    across = min(a["right"], b["right"]) > max(a["left"], b["left"])
    return across and min(a["bottom"], b["bottom"]) > max(a["top"], b["top"])


@pytest.mark.parametrize(("width", "height"), [(1280, 720), (1920, 1080)], ids=["1280", "1920"])
def test_ten_vessels_two_lost_fit_at_a_glance_and_the_preview_covers_nothing(width, height):
    # The explorer's 1280 x 720 and 1920 x 1080 with asv3 lost: 4 of the 10 rows in view (the
    # error squeezed to 50 px and wrapped over 7 lines, the row 110 px tall), and the preview
    # panel over the map tools (the truth checkbox under it) and the vessels' labels.
    model = ConsoleModel()
    model.fold_status(fleet_status())
    for target, (east, north) in TARGETS.items():
        model.fold_estimate(estimate(target, 6000.0, east, north))
    with serving(model, DryRuns()) as url, chromium_page(width=width, height=height) as page:
        page.goto(url)
        page.wait_for_function(
            "() => document.querySelectorAll('#layer-vessels g.vessel').length === 10"
            " && document.querySelectorAll('#vessels tbody tr').length === 10"
        )
        page.click("#act-replan")
        page.wait_for_selector("#preview-panel:not([hidden])")
        assert page.locator("#layer-preview-slots rect.slot.preview").count() == 8
        geometry = page.evaluate(GEOMETRY)
        rows = dict(geometry["rows"])
        assert list(rows) == list(SLOTS)
        hidden = [v for v, r in rows.items() if not inside(r, geometry["box"])]
        assert hidden == [], (hidden, geometry["box"])
        assert all(inside(r, geometry["viewport"]) for r in rows.values())
        heights = {v: round(r["bottom"] - r["top"]) for v, r in rows.items()}
        assert heights["asv3"] == heights["asv7"] == heights["asv1"], heights  # one line each
        # the whole error where the row has one line of it: the cell's tooltip
        assert dict(geometry["errors"]) == LOST
        # the preview lies over none of the map: not its tools, not the vessels' labels
        preview = geometry["preview"]
        assert not overlap(preview, geometry["map"]), (preview, geometry["map"])
        covered = [name for name, r in geometry["overlays"].items() if overlap(preview, r)]
        assert covered == []
        page.locator("#show-truth").click(trial=True)  # no element over it takes the click
        labels = dict(geometry["labels"])
        assert set(labels) == {v if v not in LOST else f"{v} LOST" for v in SLOTS}
        under = [
            (label, name)
            for label, r in labels.items()
            for name, overlay in geometry["overlays"].items()
            if overlap(r, overlay)
        ]
        assert under == []
        assert all(inside(r, geometry["map"]) for r in labels.values())
        # A click on a row shows its error in full.
        cell = '#vessels tr[data-id="asv7"] td.error'
        assert page.evaluate(f"() => document.querySelector('{cell}').scrollWidth") > (
            page.evaluate(f"() => document.querySelector('{cell}').clientWidth")
        )
        page.click('#vessels tr[data-id="asv7"]')
        page.wait_for_function(
            f"() => {{ const td = document.querySelector('{cell}');"
            " return td.scrollWidth <= td.clientWidth && td.clientHeight > 30; }"
        )


def test_the_first_view_is_fitted_to_the_area_though_it_fitted_at_one_pixel_a_metre():
    # The demo's page opened before the vessels were heard: the 300 m area fitted in the first
    # view (1 px a metre), which was kept: the area 300 px across a map of 915 x 859.
    model = ConsoleModel()
    area = [(-150.0, -150.0), (150.0, -150.0), (150.0, 150.0), (-150.0, 150.0)]
    model.fold_status(fleet_status(area=area).model_copy(update={"vessels": [], "targets": []}))
    with serving(model) as url, chromium_page(width=1500, height=900) as page:
        page.goto(url)
        page.wait_for_function("() => document.querySelectorAll('#layer-area *').length > 0")
        span = page.evaluate(
            "() => { const c = window.auvlocConsole; return [c.screen(150, 150), c.screen(-150, -150)]; }"
        )
        width_px, height_px = span[0][0] - span[1][0], span[1][1] - span[0][1]
        map_box = page.evaluate(
            "() => { const b = document.getElementById('map').getBoundingClientRect();"
            " return [b.width, b.height]; }"
        )
        # fitted with a fifth to spare, below the map's tools and left of its legend
        assert min(width_px, height_px) > 0.6 * min(map_box), (width_px, height_px, map_box)


def test_the_preview_says_how_old_it_is_and_counts_on():
    # The explorer looked at a preview for 90 s, and nothing on it said it was not new.
    model = ConsoleModel()
    model.fold_status(fleet_status())
    with serving(model, DryRuns()) as url, chromium_page() as page:
        page.goto(url)
        page.wait_for_selector("#act-replan:enabled")
        page.click("#act-replan")
        page.wait_for_selector("#preview-panel:not([hidden])")
        assert re.search(r"made [01] s ago", page.inner_text("#preview-text"))
        page.wait_for_function(
            "() => /made [2-9] s ago/.test(document.getElementById('preview-text').textContent)",
            timeout=10_000,
        )


def plot_pieces(page, cls: str) -> list[tuple[float, float]]:
    """The x extent (px) of each polyline of ``cls`` in the plot, left to right."""
    return page.evaluate(
        f"() => [...document.querySelectorAll('#plot polyline.{cls}')].map((line) => {{"
        " const xs = line.getAttribute('points').split(' ').map((p) => Number(p.split(',')[0]));"
        " return [Math.min(...xs), Math.max(...xs)]; })"
    )


def test_the_plot_leaves_a_gap_where_no_status_came():
    # The explorer's daemon gone for 75 s: F and the CRLB ran straight across the minutes in
    # which nobody measured them. Statuses every second, then none for 75 s, then every second
    # again with one in which F now could not be measured (None): F now in three pieces.
    now = time.time()
    model = ConsoleModel()
    before = [now - 300.0 + second for second in range(180)]  # up to 121 s ago
    after = [now - 45.0 + second for second in range(46)]  # from 45 s ago
    for received in before + after:
        unmeasured = abs(received - (now - 20.0)) < 0.5
        model.fold_status(
            fleet_status(objective_now=None if unmeasured else 7.158), received=received
        )
    with serving(model) as url, chromium_page() as page:
        page.goto(url)
        page.wait_for_function("() => document.querySelectorAll('#plot polyline').length > 0")
        gap = plot_pieces(page, "f-plan")
        assert len(gap) == 2
        assert len(plot_pieces(page, "crlb")) == 2
        assert len(plot_pieces(page, "f-now")) == 3
        # the 75 s between the pieces: none of the plot's width drawn over it
        span = gap[1][1] - gap[0][0]  # 300 s of plot
        assert gap[1][0] - gap[0][1] == pytest.approx(span * 76.0 / 300.0, rel=0.02)


def test_a_restarted_targets_track_is_not_joined_across_the_restart():
    # The explorer's restart: auv1 at (100, 0) after 12362 s, then the simulator started again
    # and its estimate came from (0, 190) on: a line from one to the other across the map.
    model = ConsoleModel()
    area = [(-20.0, -20.0), (120.0, -20.0), (120.0, 220.0), (-20.0, 220.0)]
    model.fold_status(fleet_status(area=area).model_copy(update={"vessels": [], "targets": []}))
    for step in range(21):
        model.fold_estimate(estimate("auv1", 12342.4 + step, 80.0 + step, 0.0))
    with serving(model) as url, chromium_page() as page:
        page.goto(url)
        page.wait_for_function("() => window.auvlocConsole.trackPoints() === 21")
        for step in range(11):
            model.fold_estimate(estimate("auv1", 22.6 + step, 0.0, 190.0 + step))
        page.wait_for_function("() => window.auvlocConsole.trackPoints() === 31")

        def ink(east: float, north: float) -> int:
            """The tracks' canvas alpha summed over 5 x 5 px around (east, north)."""
            return page.evaluate(
                "([e, n]) => { const [x, y] = window.auvlocConsole.screen(e, n);"
                " const data = document.getElementById('tracks').getContext('2d')"
                ".getImageData(Math.round(x) - 2, Math.round(y) - 2, 5, 5).data;"
                " let sum = 0; for (let i = 3; i < data.length; i += 4) sum += data[i];"
                " return sum; }",
                [east, north],
            )

        def drawn() -> tuple[bool, bool, list[int]]:
            across = [ink(100.0 - 100.0 * f, 190.0 * f) for f in (0.3, 0.4, 0.5, 0.6, 0.7)]
            return ink(90.0, 0.0) > 0, ink(0.0, 195.0) > 0, across

        # as the frame came (the new points stroked on), then the whole canvas drawn again
        assert wait_for(lambda: drawn()[:2] == (True, True), timeout_s=5.0)
        assert drawn()[2] == [0] * 5
        page.uncheck("#show-tracks")
        page.check("#show-tracks")
        assert drawn() == (True, True, [0] * 5)
