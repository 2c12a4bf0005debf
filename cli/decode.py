"""`drive decode LOG --out FILE.csv`: a python-can log decoded offline, as `drive dump` would.

Any log python-can reads (``.log`` candump, ``.asc``, ``.blf``, ``.trc``, ``.csv``, ``.db``,
``.mf4`` with asammdf, optionally ``.gz``) is fed frame by frame to the same
``can_protocol.monitor.BusMonitor`` as a live dump (E2E checked, rejected frames counted, not
written), and the accepted frames become the rows of the same CSV (``drive dump --out``'s
columns), written atomically.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any

import can
import typer
from can.io.blf import BLFParseError

from can_protocol.errors import InvalidInput
from can_protocol.monitor import BusMonitor, CsvLayout, Record
from cli.common import (
    JsonOut,
    MessageFilterOpt,
    NodeFilterOpt,
    fail,
    nodes_or_fail,
    path_option,
    print_json,
    stderr,
)


class LogFileError(InvalidInput):
    """The file is not a python-can log this machine can read; ``str`` is one line."""


_CORRUPT = (ValueError, EOFError, IndexError, KeyError, TypeError, struct.error, BLFParseError)
"""What python-can's readers raise on a file that is not what its suffix says."""


def read_log(path: Path, monitor: BusMonitor) -> Iterator[Record]:
    """The accepted records of a python-can log, in file order.

    Raises
    ------
    LogFileError
        Unknown format, unreadable or corrupt file.
    """
    try:
        reader = can.LogReader(str(path))
    except OSError as exc:
        raise LogFileError(f"cannot read {path}: {exc.strerror or exc}") from None
    except ImportError as exc:  # .mf4 without asammdf
        raise LogFileError(f"{path}: {' '.join(str(exc).split())}") from None
    except _CORRUPT as exc:
        raise LogFileError(f"{path}: not a readable log ({' '.join(str(exc).split())})") from None
    try:
        with reader:
            for msg in reader:
                if msg.is_error_frame or msg.is_remote_frame:
                    continue
                result = monitor.feed(
                    msg.timestamp, msg.arbitration_id, msg.data, msg.is_extended_id
                )
                if type(result) is Record:
                    yield result
    except OSError as exc:
        raise LogFileError(f"cannot read {path}: {exc.strerror or exc}") from None
    except _CORRUPT as exc:
        raise LogFileError(f"{path}: not a readable log ({' '.join(str(exc).split())})") from None


def _why_nothing(monitor: BusMonitor) -> str:
    """Why a log gave no row: no frame read at all, or what became of the frames read."""
    summary = monitor.summary()
    if summary.received == 0:
        return "no CAN frame in it (empty, truncated, or not a log of its suffix's format)"
    parts = {
        "rejected by the checks": sum(summary.rejected.values()),
        "from other devices": sum(summary.foreign.values()),
        "left out by --message/--node": summary.ignored,
    }
    said = ", ".join(f"{n} {what}" for what, n in parts.items() if n)
    return f"{summary.received} frames read: {said}"


def monitor_or_fail(message: list[str] | None, nodes: list[int] | None) -> BusMonitor:
    """The decoder of ``--message`` and ``--node`` (repeatable), or one line and exit 2."""
    return BusMonitor(messages=message or None, node=nodes_or_fail(nodes))


def decode(
    log: Annotated[Path, typer.Argument(help="A python-can log: .log, .asc, .blf, .trc, ...")],
    out: Annotated[
        str | None,
        typer.Option("--out", "-o", help="The CSV to write (default: LOG with .csv)."),
    ] = None,
    message: MessageFilterOpt = None,
    node: NodeFilterOpt = None,
    json_out: JsonOut = False,
) -> None:
    """Decode a python-can log file (.log, .asc, .blf, ...) through the DBC into a CSV.

    The CSV has the columns of `drive dump --out` (one row per accepted frame); frames that
    fail the E2E checks are counted, not written.
    """
    from cli.dump import RowFile

    if log.is_dir():  # '' too, which typer makes '.'
        fail(f"{log}: a directory, not a log file")
    target = path_option("--out", out) or log.with_suffix(".csv")
    if target.suffix.lower() != ".csv":
        fail(f"--out {target}: drive decode writes CSV; give a .csv file")
    if target.resolve() == log.resolve():
        fail(f"--out {target}: that is the log itself")
    if not target.parent.is_dir():
        fail(f"cannot write {target}: directory {target.parent} does not exist")
    monitor = monitor_or_fail(message, node)
    layout = CsvLayout(monitor.messages)
    # The whole log first: a corrupt one (LogFileError) leaves no CSV behind.
    decoded = [layout.cells(record) for record in read_log(log, monitor)]
    if not decoded:
        fail(f"{log}: nothing decoded, {_why_nothing(monitor)}; no CSV written")
    rows = RowFile(target, layout)
    try:
        with rows:
            for cells in decoded:
                rows.add(cells)
    except OSError as exc:
        fail(f"cannot write {target}: {exc.strerror or exc}")
    summary = monitor.summary()
    stderr.print(f"wrote {target} ({rows.written} rows)", highlight=False, soft_wrap=True)
    if json_out:
        report: dict[str, Any] = {"log": str(log), "csv": str(target), "rows": rows.written}
        print_json({**report, **summary.to_dict()})
