"""The I/O unit's framing: CRC test vector, COBS, the streaming decoder."""

from __future__ import annotations

import os

import pytest

from drivers.iounit import codec as c


def test_crc_is_ccitt_false_test_vector() -> None:
    assert c.crc16(b"123456789") == 0x29B1
    assert c.crc16(b"") == 0xFFFF


@pytest.mark.parametrize("n", [0, 1, 253, 254, 255, 509])
def test_cobs_round_trip_has_no_zero(n: int) -> None:
    for data in (bytes(n), os.urandom(n), b"\x01" * n):
        enc = c.cobs_encode(data)
        assert 0 not in enc
        assert c.cobs_decode(enc) == data


def test_frame_layout_is_cobs_of_type_seq_payload_crc_le() -> None:
    f = c.encode(c.SET_DO, 7, bytes((0x03, 0x01)))
    body = c.cobs_decode(f[:-1])
    assert f[-1] == 0
    assert body[:4] == bytes((c.SET_DO, 7, 0x03, 0x01))
    assert int.from_bytes(body[4:], "little") == c.crc16(body[:4])


def test_decoder_splits_stream_and_drops_bad_crc() -> None:
    good = c.encode(c.ACK, 1, b"\x03\x05\x00")
    bad = bytearray(c.encode(c.ACK, 2, b"\x03\x06\x00"))
    bad[2] ^= 0x40
    d = c.Decoder()
    frames = d.feed(good[:3]) + d.feed(good[3:] + bytes(bad) + good)
    assert [f.seq for f in frames] == [1, 1]
    assert d.crc_errors == 1


def test_block_payload_round_trip_and_length_check() -> None:
    p = c.block_payload(123, 100_000, 0, 1, b"\x01\x00\x02\x00", 2)
    assert c.parse_block(p, "h") == (123, 100_000, 0, 1, (1, 2))
    with pytest.raises(ValueError):
        c.parse_block(p[:-1], "h")


@pytest.mark.parametrize(("item", "most"), [("h", 112), ("i", 56)])
def test_the_largest_block_fits_a_frame_and_a_larger_one_is_refused(item: str, most: int) -> None:
    # docs/io-unit-protocol.md: 15 header bytes and n samples within the 240-byte payload.
    assert c.MAX_SAMPLES[item] == most
    size = 2 if item == "h" else 4
    p = c.block_payload(0, 100_000, 0, 1, bytes(most * size), most)
    assert len(p) <= c.MAX_PAYLOAD
    c.encode(c.ADC_BLOCK, 1, p)
    assert len(c.parse_block(p, item)[4]) == most
    with pytest.raises(ValueError, match=f"at most {most}"):
        c.parse_block(c.block_payload(0, 100_000, 0, 1, bytes((most + 1) * size), most + 1), item)
