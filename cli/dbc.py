"""`drive dbc`: the protocol's DBC, for cantools, SavvyCAN and friends."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from can_protocol.dbc import dbc_text_for_node
from cli.common import atomic_write_text, stderr, write_failed


def dbc(
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Write to FILE.dbc.")] = None,
    node: Annotated[int, typer.Option("--node", help="Node id (1..15) of the IDs.")] = 1,
) -> None:
    """Print the DBC describing every frame on the bus, or write it with --out."""
    text = dbc_text_for_node(node)
    if out is None:
        sys.stdout.write(text)
        return
    try:
        atomic_write_text(out, text)
    except OSError as exc:
        write_failed(out, exc)
    stderr.print(f"wrote {out}")
