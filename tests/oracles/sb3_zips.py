"""Edited copies of SB3 ``.zip`` fixtures, shared by the SB3 tests (``test_sb3``, ``test_untrusted_sb3``)."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import torch


def copy_zip(src: Path, dst: Path, *, data=None, tensors=None, members: dict | None = None) -> Path:
    """Copy SB3 zip ``src`` to ``dst``: ``data(d)`` edits the JSON ``data`` in place, ``tensors(sd)``
    returns the new ``policy.pth`` tensors, ``members`` maps a member name to its new bytes (``None``
    drops it; a name the archive lacks is added)."""
    members = dict(members or {})
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            blob = zin.read(item.filename)
            if item.filename in members:
                blob = members.pop(item.filename)
                if blob is None:
                    continue
            elif item.filename == "data" and data is not None:
                d = json.loads(blob)
                data(d)
                blob = json.dumps(d).encode()
            elif item.filename == "policy.pth" and tensors is not None:
                buf = io.BytesIO()
                torch.save(tensors(torch.load(io.BytesIO(blob), weights_only=True)), buf)
                blob = buf.getvalue()
            zout.writestr(item, blob)
        for extra, blob in members.items():
            zout.writestr(extra, blob)
    return dst
