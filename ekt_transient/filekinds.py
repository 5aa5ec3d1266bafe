"""What a file is, read off its first bytes: for the messages that say what a file given
to a command is not ("s.npz is not a case file (a result of ekt steady; plot it with ekt
plot)").  No package imports: the case files (``case.py``) and the result files
(``files.py``) both use it.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

#: what each kind of file the package writes is, and the command that takes it
FILE_KINDS = {
    "result": ("a result of ekt steady", "plot it with ekt plot"),
    "history": ("a history of ekt run", "draw it with ekt spacetime or ekt animate"),
    "ekt_transient checkpoint": ("a checkpoint of ekt run", "continue it with ekt run --restart"),
    "case": ("a case file", "run it with ekt steady"),
    "table": ("a table (CSV)", "a sweep table plots with ekt plot-sweep"),
}


def describe_file(path) -> tuple[str, str]:
    """What the file ``path`` is, read off its first bytes (and an .npz's ``kind``), and a
    hint of the command that takes it: for messages that say what a file is not."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(4096)
    except OSError:
        return "unreadable", ""
    if head.startswith(b"PK\x03\x04"):
        try:
            with np.load(path, allow_pickle=False) as data:
                kind = str(data["kind"]) if "kind" in data.files else (
                    "history" if "t" in data.files else "result")
        except Exception:   # noqa: BLE001 -- any failure: a zip that is none of ours
            return "a zip or .npz file ekt_transient did not write", ""
        return FILE_KINDS.get(kind, (f"an .npz file of kind {kind!r}", ""))
    if head.startswith(b"CDF") or head.startswith(b"\x89HDF"):
        return "a NetCDF file", "ekt plot, ekt spacetime and ekt plot-sweep read NetCDF"
    if b"\x00" in head:
        return "a binary file", ""
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        return "a binary file", ""
    if "[case]" in text or "mass_holdup" in text:
        return FILE_KINDS["case"]
    first = next((ln for ln in text.splitlines() if ln.strip() and not ln.startswith("#")), "")
    if "," in first:
        return FILE_KINDS["table"]
    return "a text file", ""


def not_a(path, what: str) -> str:
    """``"s.npz is not a case file (a result of ekt steady; plot it with ekt plot)"``."""
    kind, hint = describe_file(path)
    return f"{path} is not {what} ({kind}{'; ' + hint if hint else ''})"
