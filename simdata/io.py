"""Small file helpers shared by every package: atomic writes and a checksum-verified read.

Every output of the suite (JSON documents, reports, dataset index) is written through a temporary
file in the same directory and moved into place with ``os.replace``, so a killed job leaves the old
file or the new one, never half of one; files are world-readable like any other output.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path


def write_bytes_atomic(path, data: bytes, fsync: bool = False) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file + rename); returns the path.

    ``fsync``: flush the bytes to disk before the rename, for files that later writes rely on
    (a dataset's index, training checkpoints), so a power cut cannot leave an empty new file.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        os.fchmod(fd, 0o644)  # mkstemp alone would make it 0600
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            if fsync:
                fh.flush()
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_text_atomic(path, text: str, fsync: bool = False) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically (see :func:`write_bytes_atomic`)."""
    return write_bytes_atomic(path, text.encode("utf-8"), fsync=fsync)


def save_figure(fig, path, **savefig_kw) -> Path:
    """Save a matplotlib figure atomically (rendered to memory, then :func:`write_bytes_atomic`);
    the format follows the extension."""
    import io

    path = Path(path)
    buf = io.BytesIO()
    fig.savefig(buf, format=path.suffix.lstrip(".") or "png", **savefig_kw)
    return write_bytes_atomic(path, buf.getvalue())


def one_line(exc: BaseException) -> str:
    """An exception as one line, ``Type: message`` (whitespace collapsed), for error messages."""
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def write_json_atomic(path, doc, **dump_kw) -> Path:
    """Write ``doc`` as indented JSON atomically; ``dump_kw`` go to ``json.dumps`` (default ``allow_nan=False``)."""
    return write_text_atomic(path, json.dumps(doc, indent=1, **{"allow_nan": False, **dump_kw}))


def sha256(path) -> str:
    """Hex sha256 of a file, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_verified(path, sha256_hex: str | None, error: type = ValueError, what: str = "file") -> bytes:
    """Read a whole file and check its sha256 (``None``: no check); ``error`` with one line naming it."""
    path = Path(path)
    try:
        blob = path.read_bytes()
    except FileNotFoundError:
        raise error(f"{path}: file missing") from None
    except OSError as exc:
        raise error(f"{path}: cannot be read ({str(exc).splitlines()[0]})") from None
    if sha256_hex is not None and hashlib.sha256(blob).hexdigest() != sha256_hex:
        raise error(f"{path}: checksum mismatch (corrupt, or not the {what} its metadata describes)")
    return blob


def read_json(path, what: str = "JSON file") -> dict:
    """Read a JSON document; ``ValueError`` with one line naming the file if missing or corrupt."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: not found ({what})") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno}; {what})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: cannot read ({type(exc).__name__}: {str(exc).splitlines()[0]}; {what})") from None


__all__ = ["write_bytes_atomic", "write_text_atomic", "write_json_atomic", "sha256", "read_json", "read_verified"]
