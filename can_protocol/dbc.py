"""The DBC file: loading it, its identifier layout, and copies for other node ids.

``drive.dbc`` is the single source of truth for every frame. It describes node 1; the frames of
node n differ only in the low four bits of their identifiers (and in their E2E data IDs, which
equal the identifiers).
"""

from __future__ import annotations

from importlib import resources

import cantools
from cantools.database import Database

from .errors import InvalidInput

NODE_BITS = 4
NODE_MASK = (1 << NODE_BITS) - 1
DEFAULT_NODE = 1
"""The node id the shipped DBC describes and every tool uses unless told otherwise."""
MIN_NODE = 1
MAX_NODE = NODE_MASK
"""Node ids are 1..15; 0 is reserved (never sent, rejected as an unknown id on reception)."""
MAX_STANDARD_ID = 0x7FF
EXTENDED_FLAG = 0x80000000
"""Set in a node-side ``arbitration_id`` for a 29-bit (extended) identifier, as SocketCAN's
``EXTENDED_FLAG`` does: nodes see frames as ``(arbitration_id, data)``, and an extended frame
whose low 11 bits equal one of ours must never pass for it."""


DATA_ID_ATTRIBUTE = "E2EDataID"
MAX_DELTA_ATTRIBUTE = "E2EMaxDeltaCounter"
PROTOCOL_VERSION_ATTRIBUTE = "ProtocolVersion"
CYCLE_TIME_ATTRIBUTE = "GenMsgCycleTime"
"""Cycle time of a cyclic frame, ms (the usual DBC attribute; 0 or absent: not cyclic)."""


def dbc_text() -> str:
    """The shipped DBC (node 1), verbatim."""
    return resources.files(__package__).joinpath("drive.dbc").read_text(encoding="utf-8")


def load_database() -> Database:
    """The shipped DBC (node 1) as a cantools database."""
    db = cantools.database.load_string(dbc_text(), database_format="dbc")
    if not isinstance(db, Database):  # load_string may also return a diagnostics database
        raise TypeError("drive.dbc did not load as a CAN database")
    return db


def check_node(node_id: int) -> int:
    """Return ``node_id`` if it is a valid node id (1..15), else raise ``InvalidInput``."""
    if not isinstance(node_id, int) or not MIN_NODE <= node_id <= MAX_NODE:
        raise InvalidInput(f"node id must be an integer in {MIN_NODE}..{MAX_NODE}, got {node_id!r}")
    return node_id


def frame_id(message_type: int, node_id: int = DEFAULT_NODE) -> int:
    """Arbitration ID of a message type for a node: ``(message_type << 4) | node_id``."""
    return (message_type << NODE_BITS) | check_node(node_id)


def message_type_of(arbitration_id: int) -> int:
    """Message type number (ID bits 10..4) of an arbitration ID."""
    return arbitration_id >> NODE_BITS


def node_of(arbitration_id: int) -> int:
    """Node id (ID bits 3..0) of an arbitration ID."""
    return arbitration_id & NODE_MASK


def dbc_for_node(node_id: int = DEFAULT_NODE) -> Database:
    """The DBC with identifiers (and E2E data IDs) shifted to another node.

    Parameters
    ----------
    node_id : int
        1..15.

    Returns
    -------
    cantools.database.Database
        A fresh database; for node 1 it equals the shipped file.
    """
    check_node(node_id)
    db = load_database()
    for message in db.messages:
        message.frame_id = (message.frame_id & ~NODE_MASK) | node_id
        attributes = message.dbc.attributes if message.dbc is not None else {}
        if DATA_ID_ATTRIBUTE in attributes:
            attributes[DATA_ID_ATTRIBUTE].value = message.frame_id
    db.refresh()
    return db


def dbc_text_for_node(node_id: int = DEFAULT_NODE) -> str:
    """DBC text for a node: the shipped file for node 1, else cantools' rendering of the copy."""
    if check_node(node_id) == DEFAULT_NODE:
        return dbc_text()
    text: str = dbc_for_node(node_id).as_dbc_string()
    return text
