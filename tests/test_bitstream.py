"""The ``.jmoc`` container and the integer streams, against the README's spec (format version 1).

Every malformed input must raise ``JmocFormatError`` naming the path and the byte offset of the
fault; valid files must stay byte-identical to the spec.
"""

import bz2
import lzma
import struct
import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from jaxmoc.bitstream import MAX_SECTION_BYTES, decode_varints, encode_varints, pack, unpack
from jaxmoc.errors import JmocFormatError

PATH = "clip.jmoc"
INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1
#: README: method 2 is "raw LZMA2 stream with preset 9|extreme"
LZMA_FILTERS = [{"id": lzma.FILTER_LZMA2, "preset": 9 | lzma.PRESET_EXTREME}]


# -- building files by hand, from the README ---------------------------------------------------

def header(count, version=1, magic=b"JMOC"):
    return magic + struct.pack("<HH", version, count)


def section(tag, payload, method=0, stored_len=None, raw_len=None):
    """A section: tag, u8 method, u32 stored length, u32 raw length, the stored bytes."""
    stored_len = len(payload) if stored_len is None else stored_len
    raw_len = len(payload) if raw_len is None else raw_len
    return tag + struct.pack("<BII", method, stored_len, raw_len) + payload


def with_crc(body):
    return body + struct.pack("<I", zlib.crc32(body))


def container(*sections, version=1, count=None):
    return with_crc(header(len(sections) if count is None else count, version) + b"".join(sections))


def refused(data, offset, match):
    """Unpacking ``data`` raises JmocFormatError at ``offset``, its message naming path and offset."""
    with pytest.raises(JmocFormatError, match=match) as info:
        unpack(data, PATH)
    err = info.value
    assert err.offset == offset, str(err)
    assert err.path == PATH and str(err).startswith(f"{PATH} at byte {offset}: "), str(err)
    return err


def varints_refused(data, count, offset, match, base=0):
    with pytest.raises(JmocFormatError, match=match) as info:
        decode_varints(data, count, PATH, base)
    assert info.value.offset == offset, str(info.value)
    assert str(info.value).startswith(f"{PATH} at byte {offset}: ")


def zigzag(v):
    """The README's mapping 0, -1, 1, -2, ... -> 0, 1, 2, 3, ...: 2v for v >= 0, -2v - 1 below."""
    return 2 * v if v >= 0 else -2 * v - 1


def leb128(u):
    """Unsigned LEB128: 7 bits a byte, least significant first, high bit set on all but the last."""
    out = bytearray()
    while True:
        out.append((u & 0x7F) | (0x80 if u >= 0x80 else 0))
        u >>= 7
        if not u:
            return bytes(out)


# -- byte-identical format ---------------------------------------------------------------------

def test_pack_of_incompressible_sections_is_the_spec_byte_for_byte():
    # short payloads: every compressor adds more header than it saves, so method 0 (stored) wins
    sections = [(b"META", b'{"a":1}'), (b"SKEL", b""), (b"CODE", bytes([0, 1, 2, 3, 0xFE, 0xFF, 0x7F]))]
    body = b"JMOC" + struct.pack("<H", 1) + struct.pack("<H", 3)
    for tag, payload in sections:
        body += tag + struct.pack("<B", 0) + struct.pack("<I", len(payload)) + struct.pack("<I", len(payload)) + payload
    expected = body + struct.pack("<I", zlib.crc32(body))
    assert pack(sections) == expected
    assert len(expected) == 8 + 3 * 13 + 7 + 0 + 7 + 4
    assert unpack(expected) == {b"META": (b'{"a":1}', 21), b"SKEL": (b"", 41), b"CODE": (sections[2][1], 54)}


def test_pack_stores_a_compressible_section_in_its_smallest_form():
    payload = b"HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n}\n" * 40
    candidates = {
        0: payload,
        1: zlib.compress(payload, 9),
        2: lzma.compress(payload, format=lzma.FORMAT_RAW, filters=LZMA_FILTERS),
        3: bz2.compress(payload, 9),
    }
    method = min(candidates, key=lambda m: (len(candidates[m]), m))  # smallest; ties keep the lower method
    assert method != 0
    body = header(1) + section(b"SKEL", candidates[method], method, raw_len=len(payload))
    data = pack([(b"SKEL", payload)])
    assert data == with_crc(body)
    assert unpack(data) == {b"SKEL": (payload, 8 + 13)}


@pytest.mark.parametrize("method", [1, 2, 3])
def test_each_compression_method_unpacks(method):
    payload = bytes(range(256)) * 8
    stored = {1: lambda p: zlib.compress(p, 9), 3: lambda p: bz2.compress(p, 9),
              2: lambda p: lzma.compress(p, format=lzma.FORMAT_RAW, filters=LZMA_FILTERS)}[method](payload)
    data = container(section(b"CODE", stored, method, raw_len=len(payload)))
    assert unpack(data, PATH) == {b"CODE": (payload, 21)}



@settings(max_examples=40, deadline=None)
@given(st.binary(max_size=20_000) | st.integers(0, 70_000).map(lambda n: bytes(range(7)) * (n // 7)))
def test_lzma_sections_written_with_a_payload_sized_dictionary_decode_with_the_readers(payload):
    from jaxmoc.bitstream import _lzma_filters_for

    stored = lzma.compress(payload, format=lzma.FORMAT_RAW, filters=_lzma_filters_for(len(payload)))
    assert lzma.decompress(stored, format=lzma.FORMAT_RAW, filters=LZMA_FILTERS) == payload


def test_a_payload_sized_lzma_dictionary_writes_the_same_bytes_on_real_files():
    """The writer's small dictionary is for speed only: on the bundled clips' text and a code
    section's varints the stream is the one preset 9e's 64 MiB dictionary writes."""
    import jaxmoc
    from jaxmoc.bitstream import _lzma_filters_for

    texts = [open(jaxmoc.sample_path(name), "rb").read() for name in ("walk", "run")]
    rng = np.random.default_rng(0)
    payloads = [t[:n] for t in texts for n in (3000, 40_000, 300_000)]
    payloads.append(encode_varints(np.round(rng.laplace(0, 2.0, 50_000)).astype(np.int64)))
    for payload in payloads:
        small = lzma.compress(payload, format=lzma.FORMAT_RAW, filters=_lzma_filters_for(len(payload)))
        assert small == lzma.compress(payload, format=lzma.FORMAT_RAW, filters=LZMA_FILTERS)

# -- malformed containers ----------------------------------------------------------------------

GOOD = container(section(b"META", b"{}"), section(b"CODE", b"\x00\x01"))


@pytest.mark.parametrize("length", [1, 2, 3, 4, 5, 7, 8, 11])
def test_a_file_cut_inside_the_fixed_header_is_truncated_not_wrong_magic(length):
    err = refused(GOOD[:length], length, "truncated")
    assert "magic" not in str(err)


def test_wrong_magic_and_empty():
    refused(b"JMOX" + GOOD[4:], 0, "wrong magic")
    refused(b"XY", 0, "wrong magic")  # too short, but not a prefix of the magic either
    refused(b"", 0, "empty")


@pytest.mark.parametrize("version,match", [(0, "unknown format version 0"), (6, "version 6 is not supported.*upgrade"),
                                           (65535, "version 65535 is not supported")])
def test_bad_version(version, match):
    refused(container(section(b"META", b"{}"), version=version), 4, match)


@pytest.mark.parametrize("where", [6, 8, 12, 20, len(GOOD) - 5, len(GOOD) - 1])
def test_checksum_mismatch(where):
    # any byte after magic and version: the section count, a tag, a length, a payload, the CRC itself
    bad = bytearray(GOOD)
    bad[where] ^= 0x10
    refused(bytes(bad), len(GOOD) - 4, "checksum mismatch")


def test_truncated_section_header():
    # count says 2 sections, only one is there: the second header starts at the checksum
    data = container(section(b"META", b"{}"), count=2)
    refused(data, 8 + 13 + 2, "truncated section header")


@pytest.mark.parametrize("stored_len", [3, 100, 2**32 - 1])
def test_stored_length_past_the_end(stored_len):
    data = container(section(b"META", b"{}", stored_len=stored_len))
    err = refused(data, 8 + 5, f"claims {stored_len} stored bytes, 2 remain")
    assert "raw" not in str(err)


@pytest.mark.parametrize("raw_len", [MAX_SECTION_BYTES + 1, 2**32 - 1])
def test_oversized_raw_length_reports_the_raw_length(raw_len):
    # stored length 2 fits in the file; it is the raw length that breaks the cap, and it is reported
    data = container(section(b"CODE", b"xx", method=1, raw_len=raw_len))
    err = refused(data, 8 + 9, f"claims {raw_len} raw bytes, more than the limit of {MAX_SECTION_BYTES}")
    assert "claims 2 " not in str(err)


def test_raw_length_at_the_cap_passes_the_cap_and_fails_the_length_check():
    # a stored section whose header says MAX raw bytes is under the cap: refused because it holds 2
    data = container(section(b"CODE", b"xx", raw_len=MAX_SECTION_BYTES))
    refused(data, 8 + 9, f"holds 2 bytes, header says {MAX_SECTION_BYTES}")


@pytest.mark.parametrize("tag", [b"META", b"CODE"])
def test_duplicate_sections(tag):
    other = b"CODE" if tag == b"META" else b"META"
    data = container(section(tag, b"{}"), section(other, b"ab"), section(tag, b"{}"))
    refused(data, 8 + 2 * 15, f"section {tag!r} appears twice")


@pytest.mark.parametrize("method", [4, 9, 255])
def test_unknown_compression_method(method):
    data = container(section(b"META", b"{}"), section(b"CODE", b"ab", method=method))
    refused(data, 8 + 15 + 4, f"unknown compression method {method}")


@pytest.mark.parametrize("method", [1, 2, 3])
def test_section_that_does_not_decompress(method):
    data = container(section(b"CODE", b"not compressed at all", method=method, raw_len=10))
    refused(data, 8 + 13, "does not decompress|incomplete")


@pytest.mark.parametrize("extra", [b"\x00", b"junk"])
def test_bytes_after_a_compressed_stream(extra):
    payload = b"abc" * 100
    stored = zlib.compress(payload, 9) + extra
    data = container(section(b"CODE", stored, method=1, raw_len=len(payload)))
    refused(data, 8 + 13, "bytes after its end")


@pytest.mark.parametrize("raw_len", [299, 301])
def test_decompressed_length_differs_from_header(raw_len):
    payload = b"abc" * 100
    data = container(section(b"CODE", zlib.compress(payload, 9), method=1, raw_len=raw_len))
    # 299: decoding stops at 300 bytes (one past the header's length); 301: the stream ends at 300
    refused(data, 8 + 9, f"holds 300 bytes, header says {raw_len}")


def test_bytes_after_the_last_section():
    data = with_crc(header(1) + section(b"META", b"{}") + b"zz")
    refused(data, 8 + 15, "2 unexpected bytes after the last section")


# -- varints -----------------------------------------------------------------------------------

def test_zigzag_follows_the_readme():
    values = np.array([0, -1, 1, -2, 2, -3, 63, -64, 64, INT64_MAX, INT64_MIN], np.int64)
    assert [zigzag(int(v)) for v in values[:4]] == [0, 1, 2, 3]
    assert encode_varints(values[:4]) == bytes([0, 1, 2, 3])
    assert encode_varints(values) == b"".join(leb128(zigzag(int(v))) for v in values)
    assert encode_varints([64]) == bytes([0x80, 0x01])  # zigzag 128: two bytes, low 7 bits first
    assert encode_varints([INT64_MIN]) == b"\xff" * 9 + b"\x01"  # 2**64 - 1: ten bytes
    assert encode_varints(np.zeros((2, 0), np.int64)) == b""


@settings(deadline=None, max_examples=200, derandomize=True)
@given(st.one_of(
    hnp.arrays(np.int64, st.integers(0, 50)),
    st.lists(st.sampled_from([INT64_MIN, INT64_MIN + 1, -1, 0, 1, INT64_MAX - 1, INT64_MAX]), max_size=20)
    .map(lambda v: np.array(v, np.int64)),
))
def test_varint_round_trip(values):
    data = encode_varints(values)
    assert data == b"".join(leb128(zigzag(int(v))) for v in values)
    back = decode_varints(data, len(values))
    assert back.dtype == np.int64 and np.array_equal(back, values)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.sampled_from([0x00, 0x01, 0x7f, 0x80, 0x81, 0xff]), max_size=60), st.integers(-2, 3))
def test_the_short_varint_path_decodes_as_the_general_one(chosen, less):
    """Streams of mostly one-byte varints take a shorter path (:func:`_short_varints`): on any
    bytes, what it decodes is what the general path decodes, and it leaves every stream that is
    not well formed (a count the bytes do not hold exactly, a varint running past the end, ten
    bytes or more) to the general path, which names the fault."""
    import jaxmoc.bitstream as bitstream

    data = bytes(chosen)
    count = max(sum(b < 0x80 for b in data) - less, 0)
    short = bitstream._short_varints(np.frombuffer(data, np.uint8), count)
    original = bitstream._short_varints
    bitstream._short_varints = lambda raw, count: None
    try:
        general = decode_varints(data, count)
    except JmocFormatError:
        general = None
    finally:
        bitstream._short_varints = original
    if short is not None:
        assert general is not None and short.dtype == np.int64 and np.array_equal(short, general)
    elif general is not None:  # a well-formed stream left to the general path: one with a 10-byte varint
        assert any(all(b >= 0x80 for b in data[i : i + 9]) for i in range(len(data) - 8))


def test_varint_round_trip_of_the_extremes_and_nothing():
    values = np.array([INT64_MIN, INT64_MAX, 0, 1, -1], np.int64)
    assert np.array_equal(decode_varints(encode_varints(values), 5), values)
    assert decode_varints(b"", 0).shape == (0,)


@pytest.mark.parametrize("values,count", [([1, 2, 3], 2), ([1, 2, 3], 0), ([300], 0), ([-5, 70000], 1)])
def test_varints_left_over(values, count):
    data = encode_varints(values)
    used = len(encode_varints(values[:count]))
    varints_refused(data, count, 100 + used, f"{len(data) - used} bytes left over after {count} integers", base=100)


@pytest.mark.parametrize("data,count,value", [(b"\x80", 1, 0), (b"\x01\xff\xff", 2, 1), (b"\x02\x84", 2, 1),
                                              (b"\xff" * 9, 1, 0)])
def test_varint_running_past_the_end(data, count, value):
    # the last byte has its continuation bit set: the value runs past the end of the stream
    varints_refused(data, count, 7 + len(data), f"ends inside value {value} of {count}", base=7)


@pytest.mark.parametrize("data,bad_byte", [
    (b"\xff" * 9 + b"\x02", 9),          # 10th byte carries bits 63 and 64: over 64 bits
    (b"\xff" * 9 + b"\x7f", 9),          # 2**70 - 1
    (b"\x80" * 10 + b"\x00", 9),         # an overlong zero: 11 bytes
    (b"\xff" * 9 + b"\x81\x00", 9),      # continuation past the 10th byte
    (b"\x00" + b"\xff" * 9 + b"\x03", 10),  # the second value overflows
])
def test_varint_over_64_bits(data, bad_byte):
    varints_refused(data, 2 if data[0] == 0 else 1, 3 + bad_byte, "more than 64 bits", base=3)


def test_varint_at_64_bits_is_the_extreme():
    assert decode_varints(b"\xff" * 9 + b"\x01", 1).tolist() == [INT64_MIN]
    assert decode_varints(b"\xfe" + b"\xff" * 8 + b"\x01", 1).tolist() == [INT64_MAX]


@pytest.mark.parametrize("count", [4, 10**15])
def test_varint_count_the_bytes_cannot_hold_is_refused_before_allocating(count):
    varints_refused(b"\x00\x01\x02", count, 0, f"3 bytes cannot hold {count} values")


def test_negative_varint_count():
    varints_refused(b"", -1, 0, "negative")
