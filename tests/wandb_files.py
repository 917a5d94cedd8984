"""W&B's offline run files (``run-<id>.wandb``), read without W&B's internal modules.

W&B has no public reader of its offline files (the tests once used ``wandb.sdk.internal.datastore``,
an internal module that later versions removed). The files are a LevelDB log
(https://github.com/google/leveldb/blob/main/doc/log_format.md: 32 KiB blocks of records,
each a CRC-32, a length and a type, a long record split over blocks) after a 7-byte
header (``:W&B``, magic ``0xBEE1``, version 0), and each record is a ``wandb_internal_pb2.Record``
from the schema that W&B ships (``wandb.proto``). A file in any other form makes
:func:`records` skip the test, saying why.
"""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path
from typing import Iterator

import pytest

HEADER = struct.Struct("<4sHB")  # ident, magic, version
RECORD = struct.Struct("<IHB")  # checksum, length, type
BLOCK = 32768
FULL, FIRST, MIDDLE, LAST = 1, 2, 3, 4


def records(path: str | Path) -> Iterator:
    """Every record of the offline run file ``path``, in order, as W&B's ``Record`` messages."""
    try:
        from wandb.proto import wandb_internal_pb2
    except ImportError as e:
        pytest.skip(f"this W&B ships no wandb.proto schema to decode its offline run files with ({e})")
    data = Path(path).read_bytes()
    ident, magic, version = HEADER.unpack_from(data)
    if (ident, magic, version) != (b":W&B", 0xBEE1, 0):
        pytest.skip(f"{Path(path).name} is not the LevelDB log of W&B offline runs this reader knows (header {data[:7]!r})")
    offset, parts = HEADER.size, []
    while offset + RECORD.size <= len(data):
        if BLOCK - offset % BLOCK < RECORD.size:  # a block's tail too short for a record header is zero padding
            offset += BLOCK - offset % BLOCK
            continue
        checksum, length, kind = RECORD.unpack_from(data, offset)
        payload = data[offset + RECORD.size: offset + RECORD.size + length]
        offset += RECORD.size + length
        if kind == 0 and length == 0:  # padding a writer left
            continue
        assert zlib.crc32(payload, zlib.crc32(bytes([kind]))) & 0xFFFFFFFF == checksum, f"{path}: a corrupt record"
        parts.append(payload)
        if kind in (FULL, LAST):
            yield wandb_internal_pb2.Record.FromString(b"".join(parts))
            parts = []


def history(path: str | Path) -> list[dict]:
    """The history rows of an offline run file: each a dict of its keys (``_step`` included) to their values."""
    rows = []
    for record in records(path):
        if record.WhichOneof("record_type") == "history":
            row = {item.key or "/".join(item.nested_key): json.loads(item.value_json) for item in record.history.item}
            if record.history.HasField("step"):
                row.setdefault("_step", record.history.step.num)
            rows.append(row)
    return rows


def run_records(path: str | Path) -> list:
    """The ``run`` records of an offline run file (its id, project and config)."""
    return [record.run for record in records(path) if record.WhichOneof("record_type") == "run"]
