"""A flood of estimates, a third malformed, while the daemon runs (issue 6's flood test).

10,000 TargetEstimates per second for 10 s from another process: the daemon keeps answering
`status` (every query answered within its 1 s timeout), its memory stays bounded, every malformed
message is counted by cause, and the plan uses the latest valid estimates. The status latencies
are printed; bench/flood.py reports them against the 200 ms target.
"""

import statistics

import pytest

from .serving import flood

pytestmark = pytest.mark.io


@pytest.mark.timeout(300)
def test_flood_of_estimates_a_third_malformed(tmp_path):
    result = flood(tmp_path)
    report = result["report"]
    assert report["sent"]["valid"] + sum(result["malformed"].values()) == 100_000
    assert result["rejected"].by_cause.get("overload", 0) == 0
    assert set(result["rejected"].by_cause) == {"not_json", "schema", "non_finite"}
    assert result["rejected"].total == sum(result["malformed"].values())
    bounds = {bound.id: (bound.east, bound.north) for bound in result["plan"].targets}
    for target, (east, north, _) in report["last_valid"].items():
        assert bounds[target] == pytest.approx((east, north), abs=1e-9)
    assert result["rss_peak"] - result["rss_before"] < 200.0
    latencies = sorted(result["latencies"])
    print(
        f"status during the flood: {len(latencies)} queries, median "
        f"{1000 * statistics.median(latencies):.1f} ms, max {1000 * latencies[-1]:.1f} ms; "
        f"RSS {result['rss_before']:.0f} -> peak {result['rss_peak']:.0f} MB; "
        f"publisher {report['elapsed_s']:.1f} s"
    )
