"""The zenoh session every tool opens: one function from (mode, endpoints) to a zenoh.Config.

Multicast scouting is off unless asked for, so that sessions find each other only through the
endpoints given: it works in containers and CI, and tests stay on loopback. The function builds a
Config and opens nothing; the caller scopes the session with ``with zenoh.open(conf) as session:``.

References
----------
DESIGN.md, "zenoh contract" and "Known pitfalls"; zenoh's DEFAULT_CONFIG.json5 for the keys.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Literal

import zenoh

__all__ = ["DEFAULT_ENDPOINT", "ZenohMode", "zenoh_config"]

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
"""Where the simulator's embedded session listens by default, and where the other tools connect."""

ZenohMode = Literal["peer", "client", "router"]


def zenoh_config(
    *,
    mode: ZenohMode = "peer",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    multicast_scouting: bool = False,
) -> zenoh.Config:
    """A zenoh Config: ``mode``, exactly the ``listen`` and ``connect`` endpoints, scouting off.

    Endpoints have the form ``<protocol>/<address>``, e.g. ``tcp/127.0.0.1:7447``. An empty
    ``listen`` means the session listens nowhere. Raises ValueError naming a bad mode or a
    malformed endpoint.
    """
    if mode not in ("peer", "client", "router"):
        raise ValueError(f"zenoh mode {mode!r} is not one of peer, client, router")
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(multicast_scouting))
    for key, endpoints in (("listen/endpoints", listen), ("connect/endpoints", connect)):
        for endpoint in endpoints:
            try:
                conf.insert_json5(key, json.dumps([endpoint]))
            except zenoh.ZError:
                raise ValueError(
                    f"zenoh endpoint {endpoint!r} is not <protocol>/<address>, "
                    f"e.g. {DEFAULT_ENDPOINT}"
                ) from None
        conf.insert_json5(key, json.dumps(list(endpoints)))
    return conf
