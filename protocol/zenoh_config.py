"""The zenoh session every tool opens: a zenoh JSON5 config file, our own settings laid over it.

Security (TLS, mutual TLS, user/password authentication, access control) is zenoh's own, set in a
zenoh JSON5 config file exactly as zenoh documents it (``[zenoh] config_file`` in a scenario or
planner config, ``--zenoh-config FILE`` on every command). Our settings are laid over the file:
``mode`` and the ``listen``/``connect`` endpoints replace the file's when they are given, and
multicast scouting is off unless asked for, so that sessions find each other only through the
endpoints given (it works in containers and CI, and tests stay on loopback). zenoh's shared
memory is off, whatever the file says: a process that takes a payload from a local peer's
shared-memory pool maps that pool (16 MiB) and its metadata (1.25 MiB) and keeps them mapped for
its whole life, the peer long gone (eclipse-zenoh/zenoh#1700, #2787), so every console grew by
about 19 MiB at each restart of the daemon; our payloads (a status is 4 kB, a plan less) gain
nothing from it. Relative paths in
the file (certificates, keys, the user/password dictionary) are taken from the file's directory,
as our own files' paths are. The function builds a Config and opens nothing; the caller scopes the
session with ``with zenoh.open(conf) as session:``.

References
----------
docs/design.md, "zenoh keys" and "Known pitfalls"; zenoh's DEFAULT_CONFIG.json5 for the keys;
README.md, "Security".
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import zenoh

from protocol.files import MAX_NESTING, InputFileError, nests_deeper, read_text

__all__ = [
    "DEFAULT_ENDPOINT",
    "ZenohConfigError",
    "ZenohMode",
    "reached_nobody",
    "session_endpoints",
    "session_identity",
    "zenoh_config",
    "zenoh_reason",
]

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
"""Where the simulator's embedded session listens by default, and where the other tools connect."""

ZenohMode = Literal["peer", "client", "router"]

_FILE_KEYS = (
    "transport/link/tls/root_ca_certificate",
    "transport/link/tls/listen_private_key",
    "transport/link/tls/listen_certificate",
    "transport/link/tls/connect_private_key",
    "transport/link/tls/connect_certificate",
    "transport/auth/usrpwd/dictionary_file",
    "transport/auth/pubkey/public_key_file",
    "transport/auth/pubkey/private_key_file",
    "transport/auth/pubkey/known_keys_file",
)
"""Keys of a zenoh config that name files (resolved against the config file's directory)."""

_MAX_CONFIG_BYTES = 1024 * 1024


class ZenohConfigError(ValueError):
    """A zenoh config file or setting that cannot be used; the message names the file or key."""


def reached_nobody(session: zenoh.Session) -> bool:
    """True when ``session`` has no router and no peer: none of its connect endpoints answered
    (zenoh connects to those that are up before open() returns, and keeps trying the rest)."""
    info = session.info
    return not (list(info.routers_zid()) or list(info.peers_zid()))


def zenoh_reason(exc: Exception) -> str:
    """A zenoh error in one line: its messages run over several lines (a parser's caret picture)
    and end with the Rust source location, which is dropped."""
    return " ".join(str(exc).split(" at /")[0].split()).strip() or type(exc).__name__


def _load_file(path: str | Path) -> zenoh.Config:
    try:
        text = read_text(path, max_bytes=_MAX_CONFIG_BYTES)
    except InputFileError as exc:
        raise ZenohConfigError(str(exc)) from None
    # zenoh's JSON5 parser recurses per level and overflows the stack (a segfault, not an
    # error) on documents nested some 100 000 deep: bound the depth before it sees the text.
    if nests_deeper(text, json5=True):
        raise ZenohConfigError(f"{path}: nests objects or arrays more than {MAX_NESTING} deep")
    try:
        conf = zenoh.Config.from_json5(text)
    except zenoh.ZError as exc:
        raise ZenohConfigError(f"{path}: not a zenoh config: {zenoh_reason(exc)}") from None
    base = Path(path).parent
    for key in _FILE_KEYS:
        value = json.loads(conf.get_json(key))
        if not (isinstance(value, str) and value):
            continue
        named = (base / value).resolve()
        # zenoh would say only "Unable to connect", as for a router that is down
        if not named.is_file():
            kind = "a directory" if named.is_dir() else "no such file"
            raise ZenohConfigError(f"{path}: {key}: {kind} ({named})")
        conf.insert_json5(key, json.dumps(str(named)))
    return conf


def zenoh_config(
    *,
    mode: ZenohMode | None = None,
    default_mode: ZenohMode = "peer",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    multicast_scouting: bool = False,
    config_file: str | Path | None = None,
    default_endpoints: bool = False,
) -> zenoh.Config:
    """A zenoh Config: ``config_file`` (zenoh JSON5) if given, with our settings laid over it.

    ``mode`` replaces the file's (default: the file's, else ``default_mode``); shared memory is
    off (module docstring); non-empty ``listen`` and
    ``connect`` replace the file's endpoints; without them the session has the file's endpoints,
    or none (an empty ``listen`` means it listens nowhere, never zenoh's default of every
    interface). With ``default_endpoints``, a peer left with no endpoint at all listens on
    :data:`DEFAULT_ENDPOINT`, and a client with no connect endpoint connects to it. Endpoints
    have the form ``<protocol>/<address>``, e.g. ``tcp/127.0.0.1:7447`` or
    ``tls/localhost:7447``. Raises ZenohConfigError (a ValueError) naming a bad file, mode or
    endpoint.
    """
    if mode is not None and mode not in ("peer", "client", "router"):
        raise ZenohConfigError(f"zenoh mode {mode!r} is not one of peer, client, router")
    conf = zenoh.Config() if config_file is None else _load_file(config_file)
    defaults = zenoh.Config()
    if mode is not None or json.loads(conf.get_json("mode")) is None:
        conf.insert_json5("mode", json.dumps(mode or default_mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(multicast_scouting))
    # Above zenoh's 3072-byte threshold a payload goes through the sender's shared-memory pool,
    # which every receiver on the host maps and never unmaps (module docstring).
    conf.insert_json5("transport/shared_memory/enabled", json.dumps(False))
    for key, endpoints in (("listen/endpoints", listen), ("connect/endpoints", connect)):
        for endpoint in endpoints:
            try:
                conf.insert_json5(key, json.dumps([endpoint]))
            except zenoh.ZError:
                raise ZenohConfigError(
                    f"zenoh endpoint {endpoint!r} is not <protocol>/<address>, "
                    f"e.g. {DEFAULT_ENDPOINT}"
                ) from None
        if endpoints or conf.get_json(key) == defaults.get_json(key):
            conf.insert_json5(key, json.dumps(list(endpoints)))
    if default_endpoints:
        session_mode, listening, connecting = session_endpoints(conf)
        if session_mode == "peer" and not listening and not connecting:
            conf.insert_json5("listen/endpoints", json.dumps([DEFAULT_ENDPOINT]))
        elif session_mode == "client" and not connecting:
            conf.insert_json5("connect/endpoints", json.dumps([DEFAULT_ENDPOINT]))
    return conf


def session_endpoints(conf: zenoh.Config) -> tuple[str, list[str], list[str]]:
    """(mode, listen, connect) of a Config made by :func:`zenoh_config`."""
    mode = json.loads(conf.get_json("mode"))
    endpoints = []
    for key in ("listen/endpoints", "connect/endpoints"):
        value = json.loads(conf.get_json(key))
        # zenoh allows endpoints per mode ({"router": [...], "peer": [...]}).
        endpoints.append(list(value.get(mode, []) if isinstance(value, dict) else value))
    return mode, endpoints[0], endpoints[1]


def session_identity(conf: zenoh.Config) -> str | None:
    """Whom a session made from ``conf`` authenticates as, as a router's access control names
    its subjects: ``user NAME`` (user and password), ``the certificate FILE`` (mutual TLS), or
    None (anonymous: no rule names it by identity)."""
    user = json.loads(conf.get_json("transport/auth/usrpwd/user"))
    if isinstance(user, str) and user:
        return f"user {user}"
    mutual = json.loads(conf.get_json("transport/link/tls/enable_mtls"))
    certificate = json.loads(conf.get_json("transport/link/tls/connect_certificate"))
    if mutual is True and isinstance(certificate, str) and certificate:
        return f"the certificate {Path(certificate).name}"
    return None
