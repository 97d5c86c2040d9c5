"""``mission-planner upload``: one mission file to one vessel (the CLI's command calls this).

Steps: read the file (QGC ``.plan`` or ``QGC WPL 110``; neither carries the ArduPilot home
placeholder, the client adds it), read the signing key if one is given, open the connection,
upload (a progress bar on stderr where progress is shown, protocol.console), optionally download back and compare,
optionally start the mission. Every failure is an UploadError with one line naming the cause and
the exit code: 2 for bad input (the file, its items, the key, the connection string), 1 for the
vessel or the link.
"""

from __future__ import annotations

from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from mission_planner.mavlink import MissionClient, MissionResult, Outcome, Signing, open_transport
from mission_planner.mavlink.transfer import UploadStep, check_items
from mission_planner.mavlink.transport import Transport
from protocol.connections import ConnectionStringError
from protocol.console import BAD_INPUT, FAILED, progress_console
from protocol.missions import MissionFileError, read_qgc_plan, read_wpl
from protocol.scenario import read_signing_key

__all__ = ["UploadError", "upload_mission_file"]


class UploadError(Exception):
    """Why an upload did not happen (one line), and the exit code that says which kind."""

    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.code = code


def upload_mission_file(
    connection: str,
    *,
    plan: Path | None,
    wpl: Path | None,
    sysid: int,
    compid: int,
    start: bool,
    verify: bool,
    heartbeat_timeout_s: float,
    arm: bool = False,
    signing_key: Path | None,
    zenoh_config_file: Path | None = None,
) -> str:
    """Upload the mission in ``plan`` or ``wpl`` to vessel ``sysid``; the line that says so.

    ``start`` runs it (ArduPilot: from its first item, in AUTO); ``arm`` arms a disarmed vessel
    first (its motors: so only when asked). A vessel started disarmed does not move, and the
    line says so.

    ``zenoh_config_file`` (zenoh JSON5: TLS, credentials) is for a ``zenoh:`` connection.
    """
    source = plan if wpl is None else wpl
    if source is None or (plan is not None and wpl is not None):
        raise UploadError("give exactly one of --plan FILE.plan and --wpl FILE", BAD_INPUT)
    if arm and not start:
        raise UploadError("--arm arms the vessel to run the mission: it needs --start", BAD_INPUT)
    try:
        items, _home = read_wpl(source) if source is wpl else read_qgc_plan(source)
    except MissionFileError as exc:
        raise UploadError(str(exc), BAD_INPUT) from None
    if not items:
        raise UploadError(f"{source}: no mission items (only a home position)", BAD_INPUT)
    problem = check_items(items, mavlink.MAV_MISSION_TYPE_MISSION)
    if problem is not None:
        raise UploadError(f"{source}: {problem}", BAD_INPUT)
    signing = None
    if signing_key is not None:
        try:
            signing = Signing(read_signing_key(signing_key))
        except ValueError as exc:
            raise UploadError(f"--signing-key: {exc}", BAD_INPUT) from None
    try:
        transport = open_transport(connection, signing=signing, zenoh_config_file=zenoh_config_file)
    except ValueError as exc:
        unknown = isinstance(exc, ConnectionStringError) and exc.unknown_form
        zenoh_form = "; or zenoh:PREFIX[@ENDPOINT]" if unknown else ""
        raise UploadError(f"--to: {exc}{zenoh_form}", BAD_INPUT) from None
    except OSError as exc:
        raise UploadError(f"cannot open {connection}: {exc}", FAILED) from None
    with transport:
        client = MissionClient(
            transport.link(sysid), sysid, compid, heartbeat_timeout_s=heartbeat_timeout_s
        )
        outcome = _upload_with_progress(client, items, verify)
        if outcome.result is MissionResult.INVALID_INPUT:  # refused before anything was sent
            raise UploadError(f"{source}: {outcome.detail}", BAD_INPUT)
        if not outcome.ok:
            problem = transport.signing_problem(sysid)
            if problem is None and outcome.result is MissionResult.NO_HEARTBEAT:
                problem = _silence(transport, sysid)
            line = f"{outcome}" + ("" if problem is None else f" ({problem})")
            if _may_have_changed(outcome):
                line += f"; {PARTIAL_UPLOAD}"
            raise UploadError(line, FAILED)
        summary = _summary(sysid, items, outcome, verify)
        if start:
            armed = client.state.armed  # as its latest HEARTBEAT says
            if arm and not armed:
                arming = client.arm(True)
                if not arming.ok:
                    raise UploadError(f"{summary}; arming failed: {arming}", FAILED)
                armed = True
            started = client.start()
            if not started.ok:
                raise UploadError(f"{summary}; start failed: {started}", FAILED)
            summary += ", mission started"
            if not armed:
                summary += " (the vessel is disarmed: it will not move until armed; --arm)"
    return summary


PARTIAL_UPLOAD = (
    "the vessel may now hold part of the new mission, the rest of its old one after it "
    "(ArduPilot writes each item as it arrives): upload again before you start it"
)


def _may_have_changed(outcome: Outcome) -> bool:
    """Whether a failed upload may have rewritten part of the vessel's mission: ArduPilot cuts it
    to the new count on MISSION_COUNT and writes each item as it comes, unless it refused the
    count (its answer at SEND_COUNT) or nothing was sent (no step); a MISMATCH is a whole
    upload that reads back otherwise."""
    if outcome.step is None or outcome.result is MissionResult.MISMATCH:
        return False
    refused_count = outcome.step is UploadStep.SEND_COUNT and outcome.result.value.startswith(
        "MAV_MISSION_"
    )
    return not refused_count


def _silence(transport: Transport, sysid: int) -> str | None:
    """Why no heartbeat came from ``sysid``: the link reached nobody, other systems spoke, or
    nothing at all was heard (a wrong port or prefix)."""
    unreached = transport.unreached()
    if unreached is not None:
        return unreached
    heard = transport.heard_systems()
    if sysid in heard:
        return None
    if heard:
        systems = f"system{'s' if len(heard) > 1 else ''} {', '.join(map(str, heard))}"
        return f"heard {systems} there, not {sysid}: is --sysid right?"
    return f"nothing at all was heard on {transport.name}"


def _upload_with_progress(client: MissionClient, items: list, verify: bool) -> Outcome:
    console = progress_console()
    if console is None:
        return client.upload(items, verify=verify)
    columns = (
        TextColumn("uploading"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )
    with Progress(*columns, console=console, transient=True) as bar:
        task = bar.add_task("upload", total=None)
        return client.upload(
            items,
            verify=verify,
            progress=lambda done, total: bar.update(task, completed=done, total=total),
        )


def _summary(sysid: int, items: list, outcome: Outcome, verify: bool) -> str:
    placeholder = len(outcome.items) - len(items)
    what = f"{len(items)} items" + (" after the home placeholder" if placeholder else "")
    checked = ", downloaded back and identical" if verify else ""
    return f"system {sysid} accepted {what}{checked}"
