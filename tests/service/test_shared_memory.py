"""No shared memory between our zenoh sessions: a subscriber keeps nothing of a publisher that
restarted (console finding 9: each daemon restart had added 19.4 MiB to every console's RSS)."""

import subprocess
import sys
from pathlib import Path

import pytest
import zenoh

from protocol import keys
from protocol.zenoh_config import zenoh_config
from tests.support.net import free_port, wait_for

pytestmark = [
    pytest.mark.io,
    pytest.mark.skipif(not Path("/proc/self/maps").exists(), reason="reads /proc/self/maps"),
]

# a planner status of 3 vessels and 3 targets: over zenoh's 3 072-byte shared-memory threshold
STATUS_BYTES = 4_189

PUBLISHER = """
import sys, time, zenoh
from protocol import keys
from protocol.zenoh_config import zenoh_config
with zenoh.open(zenoh_config(mode="peer", connect=[sys.argv[1]])) as session:
    publisher = session.declare_publisher(keys.planner_status("auvloc"))
    for _ in range(20):
        publisher.put(sys.argv[2].encode() * int(sys.argv[3]))
        time.sleep(0.05)
"""


def zenoh_shared_memory_mapped() -> int:
    """Bytes of zenoh's /dev/shm segments mapped into this process."""
    mapped = 0
    for line in Path("/proc/self/maps").read_text().splitlines():
        fields = line.split()
        if len(fields) == 6 and fields[5].startswith("/dev/shm/") and fields[5].endswith(".zenoh"):
            start, end = (int(address, 16) for address in fields[0].split("-"))
            mapped += end - start
    return mapped


def test_a_subscriber_maps_nothing_of_publishers_that_came_and_went():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    heard: list[bytes] = []
    with zenoh.open(zenoh_config(mode="peer", listen=[endpoint])) as session:
        session.declare_subscriber(
            keys.planner_status("auvloc"), lambda sample: heard.append(sample.payload.to_bytes())
        )
        mapped_before = zenoh_shared_memory_mapped()
        for generation in "abc":  # three daemons, one after the other
            subprocess.run(
                [sys.executable, "-c", PUBLISHER, endpoint, generation, str(STATUS_BYTES)],
                check=True,
                timeout=60,
            )
            assert wait_for(lambda g=generation: g.encode() * STATUS_BYTES in heard, 10.0)
        # Before: 3 x 17.25 MiB (each publisher's 16 MiB pool and 1.25 MiB of metadata), kept
        # mapped for the subscriber's lifetime (eclipse-zenoh/zenoh#2787).
        assert zenoh_shared_memory_mapped() == mapped_before
