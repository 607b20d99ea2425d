"""Pure-python TFRecord reading and writing for `tf.train.Example`, without TensorFlow.

Wire format (tensorflow/core/lib/io/record_writer.cc): each record is

    uint64 length (little endian) | uint32 masked_crc32c(length bytes) |
    data[length]                  | uint32 masked_crc32c(data)

with `masked(crc) = ((crc >> 15) | (crc << 17)) + 0xa282ead8` (mod 2³²), and CRC-32C the
Castagnoli polynomial (reflected 0x82f63b78). A ZLIB- or GZIP-compressed file is one deflate
stream around that framing (`TFRecordOptions(compression_type="ZLIB")`).

`tf.train.Example` is a small protobuf (tensorflow/core/example/{example,feature}.proto):

    Example  { Features features = 1; }
    Features { map<string, Feature> feature = 1; }      // map entry: key = 1, value = 2
    Feature  { oneof kind { BytesList bytes_list = 1; FloatList float_list = 2;
                            Int64List int64_list = 3; } }
    BytesList { repeated bytes value = 1; }  FloatList { repeated float value = 1 [packed]; }
    Int64List { repeated int64 value = 1 [packed]; }

The decoder below accepts both packed and unpacked repeated scalars, as protobuf parsers must.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from defonet.errors import DataError, UserError

COMPRESSIONS = ("auto", "none", "zlib", "gzip")
_MASK_DELTA = 0xA282EAD8
_CASTAGNOLI_REFLECTED = 0x82F63B78
_HEADER_BYTES = 12  # uint64 length + uint32 masked CRC
_READ_CHUNK_BYTES = 1 << 20


def _crc32c_tables() -> list[list[int]]:
    """Slicing-by-8 tables: table[k][b] is the CRC of byte b followed by k zero bytes."""
    base = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ _CASTAGNOLI_REFLECTED if crc & 1 else crc >> 1
        base.append(crc)
    tables = [base]
    for _ in range(7):
        previous = tables[-1]
        tables.append([(previous[b] >> 8) ^ base[previous[b] & 0xFF] for b in range(256)])
    return tables


_T = _crc32c_tables()


def crc32c(data: bytes, crc: int = 0) -> int:
    """CRC-32C (Castagnoli) of `data`, continuing from `crc` (0 for a fresh checksum).

    Slicing-by-8 processes eight bytes per Python iteration, which keeps a few MB of records
    to well under a second without a compiled dependency.
    """
    t0, t1, t2, t3, t4, t5, t6, t7 = _T
    crc ^= 0xFFFFFFFF
    view = memoryview(data).cast("B")
    n_words = len(view) // 8
    if n_words:
        words = np.frombuffer(view[: n_words * 8], dtype="<u4").tolist()
        for i in range(0, 2 * n_words, 2):
            low = words[i] ^ crc
            high = words[i + 1]
            crc = (
                t7[low & 0xFF]
                ^ t6[(low >> 8) & 0xFF]
                ^ t5[(low >> 16) & 0xFF]
                ^ t4[low >> 24]
                ^ t3[high & 0xFF]
                ^ t2[(high >> 8) & 0xFF]
                ^ t1[(high >> 16) & 0xFF]
                ^ t0[high >> 24]
            )
    for byte in view[n_words * 8 :]:
        crc = t0[(crc ^ byte) & 0xFF] ^ (crc >> 8)
    return crc ^ 0xFFFFFFFF


def masked_crc32c(data: bytes) -> int:
    """TFRecord's masked CRC: a CRC of data that itself holds CRCs is a poor check, so rotate."""
    crc = crc32c(data)
    return (((crc >> 15) | (crc << 17)) + _MASK_DELTA) & 0xFFFFFFFF


# --------------------------------------------------------------------------- record framing


def _detect_compression(path: Path, head: bytes) -> str:
    # A plain TFRecord opens with a length whose masked CRC follows; that settles it first,
    # since a length's low bytes could look like a zlib header (e.g. 40056 = 0x9c78).
    if len(head) >= _HEADER_BYTES and masked_crc32c(head[:8]) == struct.unpack("<I", head[8:12])[0]:
        return "none"
    if head[:2] == b"\x1f\x8b":
        return "gzip"
    # A zlib header is 0x78 then a byte making the 16-bit value divisible by 31.
    if len(head) >= 2 and head[0] & 0x0F == 8 and (head[0] << 8 | head[1]) % 31 == 0:
        return "zlib"
    return "none"


def _decompressor(compression: str):
    if compression == "zlib":
        return zlib.decompressobj()
    if compression == "gzip":
        return zlib.decompressobj(16 + zlib.MAX_WBITS)
    return None


def _raw_chunks(path: Path, compression: str) -> Iterator[bytes]:
    """The uncompressed byte stream of a TFRecord file, in chunks."""
    with open(path, "rb") as handle:
        head = handle.read(_HEADER_BYTES)
        handle.seek(0)
        kind = _detect_compression(path, head) if compression == "auto" else compression
        decompressor = _decompressor(kind)
        for chunk in iter(lambda: handle.read(_READ_CHUNK_BYTES), b""):
            if decompressor is None:
                yield chunk
                continue
            try:
                yield decompressor.decompress(chunk)
            except zlib.error as exc:
                raise DataError(f"{path}: not a valid {kind.upper()} stream ({exc})") from None
        if decompressor is not None:
            yield decompressor.flush()
            if not decompressor.eof:
                raise DataError(f"{path}: {kind.upper()} stream is truncated (file cut short?)")


def read_records(
    path: str | Path, compression: str = "auto", check_crc: bool = True
) -> Iterator[bytes]:
    """Yield the payload of every record; a bad CRC or a cut-off record is a one-line DataError."""
    path = Path(path)
    if compression not in COMPRESSIONS:
        raise UserError(
            f"tfrecord compression must be one of {list(COMPRESSIONS)}, got {compression!r}"
        )
    if not path.is_file():
        raise DataError(f"tfrecord file not found: {path}")
    buffer = bytearray()
    position = 0
    number = 0
    for chunk in _raw_chunks(path, compression):
        buffer += chunk
        while True:
            record, consumed = _next_record(buffer, position, path, number, check_crc)
            if record is None:
                break
            position += consumed
            number += 1
            yield record
        if position > _READ_CHUNK_BYTES:  # drop consumed bytes now and then, not per record
            del buffer[:position]
            position = 0
    if position != len(buffer):
        raise DataError(
            f"{path}: record {number} is truncated "
            f"({len(buffer) - position} stray bytes at the end)"
        )


def _next_record(buffer: bytearray, position: int, path: Path, number: int, check_crc: bool):
    if len(buffer) - position < _HEADER_BYTES:
        return None, 0
    length_bytes = bytes(buffer[position : position + 8])
    (length,) = struct.unpack("<Q", length_bytes)
    (length_crc,) = struct.unpack("<I", buffer[position + 8 : position + 12])
    if check_crc and masked_crc32c(length_bytes) != length_crc:
        raise DataError(
            f"{path}: record {number} has a bad length CRC (corrupt or not a TFRecord file)"
        )
    end = position + _HEADER_BYTES + length + 4
    if len(buffer) < end:
        return None, 0
    data = bytes(buffer[position + _HEADER_BYTES : end - 4])
    (data_crc,) = struct.unpack("<I", buffer[end - 4 : end])
    if check_crc and masked_crc32c(data) != data_crc:
        raise DataError(f"{path}: record {number} has a bad data CRC (corrupt file)")
    return data, end - position


def frame_record(data: bytes) -> bytes:
    length = struct.pack("<Q", len(data))
    return (
        length
        + struct.pack("<I", masked_crc32c(length))
        + data
        + struct.pack("<I", masked_crc32c(data))
    )


def write_records(path: str | Path, records: Iterable[bytes], compression: str = "zlib") -> Path:
    """Write framed records (compressed as one stream, like TF's ZLIB option); atomic."""
    import os

    path = Path(path)
    if compression not in ("none", "zlib", "gzip"):
        raise UserError(f"tfrecord compression must be none, zlib or gzip, got {compression!r}")
    raw = b"".join(frame_record(r) for r in records)
    if compression == "zlib":
        raw = zlib.compress(raw)
    elif compression == "gzip":
        packer = zlib.compressobj(wbits=16 + zlib.MAX_WBITS)
        raw = packer.compress(raw) + packer.flush()
    partial = path.with_name(f"{path.name}.partial-{os.getpid()}")
    partial.write_bytes(raw)
    os.replace(partial, path)
    return path


# --------------------------------------------------------------------------- protobuf


@dataclass(frozen=True)
class Feature:
    """One `tf.train.Feature`: kind is "bytes", "float" or "int64"; values a list or array."""

    kind: str
    values: list[bytes] | np.ndarray


class _ProtoError(ValueError):
    pass


def _varint(buf: bytes, pos: int) -> tuple[int, int]:
    result = 0
    shift = 0
    while True:
        if pos >= len(buf):
            raise _ProtoError("varint runs past the end")
        byte = buf[pos]
        pos += 1
        result |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return result, pos
        shift += 7
        if shift > 63:
            raise _ProtoError("varint longer than 10 bytes")


def _fields(buf: bytes) -> Iterator[tuple[int, int, object]]:
    """(field number, wire type, value): value is an int for varint/fixed, bytes for LEN."""
    pos = 0
    while pos < len(buf):
        key, pos = _varint(buf, pos)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, pos = _varint(buf, pos)
        elif wire == 1:
            value, pos = buf[pos : pos + 8], pos + 8
        elif wire == 2:
            size, pos = _varint(buf, pos)
            value, pos = buf[pos : pos + size], pos + size
        elif wire == 5:
            value, pos = buf[pos : pos + 4], pos + 4
        else:
            raise _ProtoError(f"unsupported wire type {wire}")
        if pos > len(buf):
            raise _ProtoError("field runs past the end")
        yield number, wire, value


def _signed64(value: int) -> int:
    return value - (1 << 64) if value >= 1 << 63 else value


def _decode_list(kind: str, buf: bytes):
    if kind == "bytes":
        return [bytes(v) for n, w, v in _fields(buf) if n == 1 and w == 2]
    if kind == "float":
        parts = []
        for n, w, v in _fields(buf):
            if n != 1:
                continue
            if w not in (2, 5):
                raise _ProtoError(f"float_list value with wire type {w}")
            if w == 2 and len(v) % 4:
                raise _ProtoError("packed float_list length is not a multiple of 4")
            parts.append(bytes(v))
        return np.frombuffer(b"".join(parts), dtype="<f4").copy()
    values = []
    for n, w, v in _fields(buf):
        if n != 1:
            continue
        if w == 0:
            values.append(_signed64(v))
        elif w == 2:
            pos = 0
            while pos < len(v):
                item, pos = _varint(v, pos)
                values.append(_signed64(item))
        else:
            raise _ProtoError(f"int64_list value with wire type {w}")
    return np.asarray(values, dtype=np.int64)


_KINDS = {1: "bytes", 2: "float", 3: "int64"}


def _decode_feature(buf: bytes) -> Feature:
    found = None
    for number, wire, value in _fields(buf):
        if number in _KINDS and wire == 2:
            found = Feature(_KINDS[number], _decode_list(_KINDS[number], value))
    if found is None:  # an empty Feature is legal protobuf; treat it as an empty bytes list
        return Feature("bytes", [])
    return found


def decode_example(payload: bytes) -> dict[str, Feature]:
    """Decode a serialized `tf.train.Example` into {key: Feature}; malformed → DataError."""
    try:
        features: dict[str, Feature] = {}
        for number, wire, value in _fields(payload):
            if number != 1 or wire != 2:
                continue  # unknown Example fields are skipped, as protobuf requires
            for entry_number, entry_wire, entry in _fields(value):
                if entry_number != 1 or entry_wire != 2:
                    continue
                key, feature = None, Feature("bytes", [])
                for n, w, v in _fields(entry):
                    if n == 1 and w == 2:
                        key = bytes(v).decode("utf-8")
                    elif n == 2 and w == 2:
                        feature = _decode_feature(v)
                if key is None:
                    raise _ProtoError("feature map entry without a key")
                features[key] = feature
        return features
    except (_ProtoError, UnicodeDecodeError) as exc:
        raise DataError(f"record is not a valid tf.train.Example ({exc})") from None


def _encode_varint(value: int) -> bytes:
    value &= (1 << 64) - 1
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def _len_field(number: int, data: bytes) -> bytes:
    return _encode_varint(number << 3 | 2) + _encode_varint(len(data)) + data


def encode_feature(value) -> bytes:
    """Serialize one Feature: bytes/str or a list of them → bytes_list; float arrays → packed
    float_list; integer arrays → packed int64_list (what TF itself writes)."""
    if isinstance(value, Feature):
        kind, values = value.kind, value.values
    elif isinstance(value, (bytes, str)):
        kind, values = "bytes", [value]
    elif isinstance(value, (list, tuple)) and value and isinstance(value[0], (bytes, str)):
        kind, values = "bytes", list(value)
    else:
        array = np.asarray(value)
        kind = "int64" if np.issubdtype(array.dtype, np.integer) else "float"
        values = array.reshape(-1)
    if kind == "bytes":
        items = [v.encode() if isinstance(v, str) else bytes(v) for v in values]
        body = b"".join(_len_field(1, item) for item in items)
        return _len_field(1, body)
    if kind == "float":
        packed = np.asarray(values, dtype="<f4").tobytes()
        return _len_field(2, _len_field(1, packed) if packed else b"")
    varints = b"".join(_encode_varint(int(v)) for v in np.asarray(values, dtype=np.int64))
    return _len_field(3, _len_field(1, varints) if varints else b"")


def encode_example(features: Mapping[str, object]) -> bytes:
    """Serialize a `tf.train.Example` (keys sorted, so the same features give the same bytes)."""
    entries = b"".join(
        _len_field(1, _len_field(1, key.encode()) + _len_field(2, encode_feature(features[key])))
        for key in sorted(features)
    )
    return _len_field(1, entries)


def read_examples(
    path: str | Path, compression: str = "auto", check_crc: bool = True
) -> Iterator[dict[str, Feature]]:
    """Decode every record of a TFRecord file as a `tf.train.Example`."""
    for number, payload in enumerate(read_records(path, compression, check_crc)):
        try:
            yield decode_example(payload)
        except DataError as exc:
            raise DataError(f"{path}: record {number}: {exc}") from None
