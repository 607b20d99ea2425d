"""What kind of file a user handed in, from its first bytes (magic numbers), checked at the door.

A checkpoint that is really a PNG, a camera YAML that is really a zip, a depth `.npy` that is a
renamed PNG: each reader calls `require_kind` before decoding, so the user reads "camera file
x.yaml is a PNG image, not YAML text" instead of a decoder's message about bytes.
"""

from __future__ import annotations

from pathlib import Path

from defonet.errors import UserError

#: (leading bytes, kind) — the kinds users plausibly mix up, longest signatures first.
SIGNATURES: tuple[tuple[bytes, str], ...] = (
    (b"SQLite format 3\x00", "sqlite"),
    (b"\x89PNG\r\n\x1a\n", "png"),
    (b"\x89HDF\r\n\x1a\n", "hdf5"),
    (b"\x93NUMPY", "npy"),
    (b"PK\x03\x04", "zip"),
    (b"PK\x05\x06", "zip"),  # an empty zip
    (b"\xff\xd8\xff", "jpeg"),
    (b"GIF87a", "gif"),
    (b"GIF89a", "gif"),
    (b"II*\x00", "tiff"),
    (b"MM\x00*", "tiff"),
    (b"%PDF", "pdf"),
    (b"\x1f\x8b", "gzip"),
    (b"\x7fELF", "executable"),
)
#: How each kind reads in a message.
DESCRIPTIONS = {
    "sqlite": "an SQLite database", "png": "a PNG image", "hdf5": "an HDF5 file",
    "npy": "a NumPy .npy array", "zip": "a zip archive (.npz or PyTorch checkpoint)",
    "jpeg": "a JPEG image", "gif": "a GIF image", "tiff": "a TIFF image", "pdf": "a PDF document",
    "gzip": "a gzip file", "executable": "an executable", "pickle": "a Python pickle",
    "text": "text", "empty": "an empty file", "binary": "binary data of no known kind",
}
#: Bytes read to tell text from binary.
_HEAD_BYTES = 4096


def sniff(path: str | Path) -> str:
    """The kind of the file at `path` (a key of `DESCRIPTIONS`); an unreadable file is a
    UserError naming it."""
    try:
        with open(path, "rb") as handle:
            head = handle.read(_HEAD_BYTES)
    except OSError as exc:
        raise UserError(f"cannot read {path}: {exc.strerror or exc}") from None
    if not head:
        return "empty"
    for signature, kind in SIGNATURES:
        if head.startswith(signature):
            return kind
    if head[0] == 0x80 and len(head) > 1 and 2 <= head[1] <= 5:  # pickle protocol 2-5 header
        return "pickle"
    # No NUL byte in the first 4 KiB: text, in whatever encoding (the reader's decoder then
    # says "not valid UTF-8", the more useful message for a Latin-1 file).
    return "text" if b"\x00" not in head else "binary"


def load_user_yaml(path: str | Path, what: str):
    """The content of a YAML file a user handed in (`what` names it in messages: "camera
    file"): a missing file, a file of another kind or invalid UTF-8 YAML is one UserError."""
    import yaml

    path = Path(path)
    if not path.is_file():
        raise UserError(f"{what} not found: {path}")
    require_kind(path, ("text", "empty"), what, "YAML text")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise UserError(f"{what} {path} is not valid UTF-8 YAML: "
                        f"{' '.join(str(exc).split())[:300]}") from None
    key = _first_key_not_text(data)
    if key is not None:
        raise UserError(f"{what} {path}: key {key[0]!r} is not a name (YAML keys here are text)")
    return data


def _first_key_not_text(node) -> tuple | None:
    """(key,) for the first mapping key anywhere in `node` that is not a string (YAML reads
    `null:`, `1:` or `yes:` as None, an int or a bool), else None: readers name unknown keys
    by sorting them, which mixed types break."""
    if isinstance(node, dict):
        for key, value in node.items():
            if not isinstance(key, str):
                return (key,)
            found = _first_key_not_text(value)
            if found is not None:
                return found
    elif isinstance(node, list):
        for item in node:
            found = _first_key_not_text(item)
            if found is not None:
                return found
    return None


def require_kind(path: str | Path, allowed: tuple[str, ...], what: str, expected: str) -> str:
    """The file's kind if it is one of `allowed`, else a one-line UserError such as
    "camera file x.yaml is a PNG image, not YAML text"."""
    kind = sniff(path)
    if kind not in allowed:
        raise UserError(f"{what} {path} is {DESCRIPTIONS[kind]}, not {expected}")
    return kind
