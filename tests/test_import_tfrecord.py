"""The pure-python TFRecord reader: CRC-32C, framing, compression and tf.train.Example."""

from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest

from defonet.data.importers.tfrecord import (
    Feature,
    crc32c,
    decode_example,
    encode_example,
    frame_record,
    masked_crc32c,
    read_examples,
    read_records,
    write_records,
)
from defonet.errors import DataError


def bitwise_crc32c(data: bytes) -> int:
    """The textbook one-bit-at-a-time definition (Castagnoli, reflected 0x82F63B78)."""
    crc = 0xFFFFFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0x82F63B78 if crc & 1 else crc >> 1
    return crc ^ 0xFFFFFFFF


def test_crc32c_matches_published_check_values():
    # CRC catalogue check value and the iSCSI vectors of RFC 3720 §B.4.
    assert crc32c(b"123456789") == 0xE3069283
    assert crc32c(bytes(32)) == 0x8A9136AA
    assert crc32c(b"\xff" * 32) == 0x62A8AB43
    assert crc32c(bytes(range(32))) == 0x46DD794E


@pytest.mark.parametrize("length", [0, 1, 7, 8, 9, 63, 100, 1001])
def test_crc32c_slicing_equals_bitwise_definition(rng, length):
    data = rng.integers(0, 256, length, dtype=np.uint8).tobytes()
    assert crc32c(data) == bitwise_crc32c(data)


def test_crc32c_continues_across_chunks(rng):
    data = rng.integers(0, 256, 333, dtype=np.uint8).tobytes()
    assert crc32c(data[123:], crc32c(data[:123])) == crc32c(data)


def test_masked_crc_is_rotation_plus_delta():
    crc = crc32c(b"abc")
    rotated = ((crc >> 15) | (crc << 17)) & 0xFFFFFFFF
    assert masked_crc32c(b"abc") == (rotated + 0xA282EAD8) & 0xFFFFFFFF


def example_features():
    return {
        "blob": b"\x00\x01\xff",
        "names": ["a", "bé"],
        "floats": np.array([1.5, -2.25, 3e-8], dtype=np.float32),
        "ints": np.array([0, 1, -1, 2**40, -(2**62)], dtype=np.int64),
    }


@pytest.mark.parametrize("compression", ["zlib", "gzip", "none"])
def test_examples_round_trip_through_every_compression(tmp_path, compression):
    path = tmp_path / f"x-{compression}.tfrecord"
    records = [encode_example({**example_features(), "index": np.array([i])}) for i in range(3)]
    write_records(path, records, compression=compression)
    read = list(read_examples(path))  # compression auto-detected
    assert len(read) == 3
    assert [int(e["index"].values[0]) for e in read] == [0, 1, 2]
    first = read[0]
    assert first["blob"] == Feature("bytes", [b"\x00\x01\xff"])
    assert first["names"].values == [b"a", "bé".encode()]
    np.testing.assert_array_equal(first["floats"].values, example_features()["floats"])
    np.testing.assert_array_equal(first["ints"].values, example_features()["ints"])
    assert first["ints"].kind == "int64" and first["floats"].kind == "float"


def _len(number: int, data: bytes) -> bytes:
    assert len(data) < 128
    return bytes([number << 3 | 2, len(data)]) + data


def test_unpacked_repeated_scalars_decode_like_packed():
    # Old writers emit one tagged value per element (wire type 5 floats, wire type 0 ints).
    floats = b"".join(bytes([1 << 3 | 5]) + struct.pack("<f", v) for v in (0.5, 4.0))
    ints = bytes([1 << 3 | 0, 7, 1 << 3 | 0, 0x96, 0x01])  # 7 and 150
    entry_f = _len(1, _len(1, b"f") + _len(2, _len(2, floats)))
    entry_i = _len(1, _len(1, b"i") + _len(2, _len(3, ints)))
    example = _len(1, entry_f + entry_i)
    decoded = decode_example(example)
    np.testing.assert_array_equal(decoded["f"].values, [0.5, 4.0])
    np.testing.assert_array_equal(decoded["i"].values, [7, 150])


def test_malformed_protobuf_is_one_line_data_error():
    with pytest.raises(DataError, match="not a valid tf.train.Example"):
        decode_example(b"\x0a\x50\x01")  # a length field running past the end


def _write_raw(path, payloads, corrupt=None):
    raw = bytearray(b"".join(frame_record(p) for p in payloads))
    if corrupt is not None:
        raw[corrupt] ^= 0x01
    path.write_bytes(zlib.compress(bytes(raw)))
    return len(raw)


def test_bad_data_crc_names_the_record(tmp_path):
    payloads = [b"first", b"second", b"third"]
    # flip one byte inside the payload of record 1: header 12 bytes, payload, footer 4
    offset = len(frame_record(b"first")) + 12 + 2
    path = tmp_path / "bad.tfrecord"
    _write_raw(path, payloads, corrupt=offset)
    with pytest.raises(DataError, match=r"record 1 has a bad data CRC") as info:
        list(read_records(path))
    assert "\n" not in str(info.value)
    # Reading without the check shows it was only the checksum that failed.
    assert list(read_records(path, check_crc=False))[1] == b"se" + bytes([ord("c") ^ 1]) + b"ond"


def test_bad_length_crc_is_detected(tmp_path):
    path = tmp_path / "bad_len.tfrecord"
    _write_raw(path, [b"only"], corrupt=9)
    with pytest.raises(DataError, match="record 0 has a bad length CRC"):
        list(read_records(path))


def test_truncated_zlib_stream_is_reported(tmp_path):
    path = tmp_path / "cut.tfrecord"
    write_records(path, [encode_example(example_features())] * 20, compression="zlib")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(DataError, match="truncated"):
        list(read_records(path))


def test_truncated_uncompressed_record_is_reported(tmp_path):
    path = tmp_path / "cut_raw.tfrecord"
    raw = frame_record(b"complete") + frame_record(b"cut short")[:-3]
    path.write_bytes(raw)
    with pytest.raises(DataError, match="record 1 is truncated"):
        list(read_records(path, compression="none"))


def test_missing_file_is_data_error(tmp_path):
    with pytest.raises(DataError, match="not found"):
        list(read_records(tmp_path / "absent.tfrecord"))


def test_auto_detection_is_not_fooled_by_a_length_that_looks_like_zlib(tmp_path):
    payload = bytes(0x9C78)  # little-endian length 78 9c ...: a valid zlib header
    path = write_records(tmp_path / "plain.tfrecord", [payload, b"x"], compression="none")
    assert path.read_bytes()[:2] == b"\x78\x9c"
    assert [len(r) for r in read_records(path)] == [0x9C78, 1]
