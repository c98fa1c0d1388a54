"""The ``.jmoc`` container: framing, integer streams, lossless compression, validation.

Layout (all integers little-endian)::

    offset  size  field
    0       4     magic b"JMOC"
    4       2     format version (1: PGA/IK; 2: a ``representation`` in the header, see jaxmoc.codec;
                  3: a pose model in a section of its own, see jaxmoc.codec.model;
                  4: error-bounded rotation tracks in the chordal space, see jaxmoc.pyramid;
                  5: an error-bounded file's tracks stored as float32 values, see jaxmoc.codec.bounded)
    6       2     number of sections S
    8       ...   S sections, each: tag (4 ASCII bytes), method (1 byte), stored length (u32),
                  raw length (u32), then the stored bytes
    end-4   4     CRC-32 (zlib) of every byte before it

Section methods: 0 stored, 1 zlib, 2 LZMA2 raw stream, 3 bzip2; the encoder keeps whichever is
smallest. Readers check the magic, version, CRC, every length against the bytes left and against
``MAX_SECTION_BYTES`` before allocating, so a corrupt file raises :class:`JmocFormatError` naming
the byte offset, never a crash or a huge allocation deep inside.

Integer streams are zigzag LEB128 varints (``0, -1, 1, -2, ...`` -> ``0, 1, 2, 3, ...``, 7 bits a byte).
"""

from __future__ import annotations

import bz2
import functools
import lzma
import struct
import zlib

import numpy as np

from .errors import JmocFormatError

__all__ = ["MAGIC", "VERSION", "VERSIONS", "pack", "assemble", "stored_sections", "replace_section", "section_size", "unpack", "container_version", "encode_varints",
           "decode_varints", "MAX_SECTION_BYTES"]

MAGIC = b"JMOC"
#: The newest format version this module writes and reads; it reads every one of ``VERSIONS``.
VERSION = 5
VERSIONS = (1, 2, 3, 4, 5)
MAX_SECTION_BYTES = 1 << 28
#: A compressed section may inflate to at most this many times its stored size (or to
#: :data:`MIN_EXPANSION_CAP` bytes, whichever is more). A moving clip's code section inflates 20
#: to 100 times; a clip that stands still (pyramid details all zero) 1:7,000 with LZMA, more with
#: bz2, which the encoder then does not pick (it picks the smallest form within this cap). A header
#: claiming more is a decompression bomb, refused before anything is inflated.
MAX_EXPANSION = 20_000
MIN_EXPANSION_CAP = 1 << 20
_LZMA_PRESET = 9 | lzma.PRESET_EXTREME
#: What a reader decodes LZMA2 sections with: preset 9's 64 MiB dictionary, at least any writer's.
_LZMA_FILTERS = [{"id": lzma.FILTER_LZMA2, "preset": _LZMA_PRESET}]
_SECTION_HEADER = struct.Struct("<4sBII")


def _lzma_filters_for(size: int) -> list[dict]:
    """The writer's LZMA2 filters for a ``size``-byte payload: preset 9e with a dictionary no larger
    than the payload (a power of two, at least 4 KiB, at most preset 9's 64 MiB). No match reaches
    further back than the payload's start, so the stream decodes with :data:`_LZMA_FILTERS`; what
    changes is time: setting up the 64 MiB dictionary's match finder took 50 ms a call, more
    than compressing a clip's sections (measured: 0.1-26 ms a section with the same bytes out)."""
    dictionary = min(max(4096, 1 << max(size - 1, 0).bit_length()), 1 << 26)
    return [{"id": lzma.FILTER_LZMA2, "preset": _LZMA_PRESET, "dict_size": dictionary}]


def _compressors():
    return {
        1: (lambda b: zlib.compress(b, 9), zlib.decompress),
        2: (lambda b: lzma.compress(b, format=lzma.FORMAT_RAW, filters=_lzma_filters_for(len(b))),
            lambda b: lzma.decompress(b, format=lzma.FORMAT_RAW, filters=_LZMA_FILTERS)),
        3: (lambda b: bz2.compress(b, 9), bz2.decompress),
    }


#: Payloads up to this size keep their smallest form for the next pack (an encoder that checks a
#: file and then rewrites its header packs the same code section twice); larger ones are not kept.
_REMEMBERED_PAYLOAD = 1 << 22


def _smallest_form(payload: bytes) -> tuple[int, bytes]:
    """``(method, stored bytes)``: the payload's smallest form."""
    return _remembered_form(payload) if len(payload) <= _REMEMBERED_PAYLOAD else _compressed_form(payload)


@functools.lru_cache(maxsize=8)
def _remembered_form(payload: bytes) -> tuple[int, bytes]:
    return _compressed_form(payload)


def _compressed_form(payload: bytes) -> tuple[int, bytes]:
    method, stored = 0, payload
    for m, (compress, _) in _compressors().items():
        candidate = compress(payload)
        # a form the reader would refuse as a bomb is not a form (only a clip still for hours comes near)
        if len(candidate) < len(stored) and _within_expansion(len(payload), len(candidate)):
            method, stored = m, candidate
    return method, stored


def _within_expansion(raw_len: int, stored_len: int) -> bool:
    """Whether a section of ``stored_len`` bytes may inflate to ``raw_len`` (see :data:`MAX_EXPANSION`)."""
    return raw_len <= max(MIN_EXPANSION_CAP, MAX_EXPANSION * stored_len)


def pack(sections: list[tuple[bytes, bytes]], version: int = 1) -> bytes:
    """Container bytes of ``[(tag, payload), ...]``; each payload stored in its smallest form."""
    records = []
    for tag, payload in sections:
        if len(tag) != 4:
            raise ValueError("section tags are 4 bytes")
        records.append((tag, *_smallest_form(bytes(payload)), len(payload)))
    return assemble(records, version)


def assemble(records: list[tuple[bytes, int, bytes, int]], version: int = 1) -> bytes:
    """Container bytes of section records ``[(tag, method, stored bytes, raw length), ...]`` as
    they are (no compression: :func:`stored_sections` of a container gives them back)."""
    if version not in VERSIONS:
        raise ValueError(f"version must be one of {VERSIONS}")
    out = bytearray(MAGIC + struct.pack("<HH", version, len(records)))
    for tag, method, stored, raw_len in records:
        out += _SECTION_HEADER.pack(tag, method, len(stored), raw_len) + stored
    out += struct.pack("<I", zlib.crc32(bytes(out)))
    return bytes(out)


def stored_sections(data: bytes, path=None) -> list[tuple[bytes, int, bytes, int]]:
    """The section records of a container, in order, as stored (validated by :func:`unpack`):
    what :func:`assemble` puts back together byte for byte."""
    sections = unpack(data, path)
    records = []
    for tag, (payload, start) in sections.items():
        _, method, stored_len, raw_len = _SECTION_HEADER.unpack_from(data, start - _SECTION_HEADER.size)
        records.append((tag, method, bytes(data[start:start + stored_len]), raw_len))
    return records


_FIXED_HEADER = 8  # magic, version, section count
_CRC_BYTES = 4


def unpack(data: bytes, path=None) -> dict[bytes, tuple[bytes, int]]:
    """``{tag: (payload, offset of the section)}`` of a container, validating everything.

    Every fault raises :class:`JmocFormatError` with ``path`` and the byte offset of the fault:
    a file too short for the fixed header and checksum, wrong magic, an unsupported version, a
    checksum mismatch, a section header or stored bytes running past the end, a raw length over
    ``MAX_SECTION_BYTES``, an unknown compression method, a tag seen twice, a section that does not
    decompress to exactly its raw length, bytes left after the last section.
    """
    data = bytes(data)
    n = len(data)
    if n == 0:
        raise JmocFormatError(path, 0, "empty file: not a .jmoc file")
    head = min(n, len(MAGIC))
    if data[:head] != MAGIC[:head]:
        raise JmocFormatError(path, 0, "wrong magic bytes: not a .jmoc file")
    if n < _FIXED_HEADER + _CRC_BYTES:
        raise JmocFormatError(path, n, f"truncated: the file ends at byte {n}, inside the "
                              f"{_FIXED_HEADER + _CRC_BYTES}-byte fixed header and checksum")
    version, count = struct.unpack_from("<HH", data, 4)
    if version not in VERSIONS:
        if version > VERSION:
            message = f"format version {version} is not supported (this jaxmoc reads {VERSION}); upgrade jaxmoc to read it"
        else:
            message = f"unknown format version {version}"
        raise JmocFormatError(path, 4, message)
    end = n - _CRC_BYTES
    (crc,) = struct.unpack_from("<I", data, end)
    if zlib.crc32(data[:end]) != crc:
        raise JmocFormatError(path, end, "checksum mismatch: the file is corrupt or truncated")
    sections: dict[bytes, tuple[bytes, int]] = {}
    offset = _FIXED_HEADER
    for _ in range(count):
        if offset + _SECTION_HEADER.size > end:
            raise JmocFormatError(path, offset, f"truncated section header: {end - offset} bytes remain "
                                  f"before the checksum, a section header takes {_SECTION_HEADER.size}")
        tag, method, stored_len, raw_len = _SECTION_HEADER.unpack_from(data, offset)
        start = offset + _SECTION_HEADER.size
        if tag in sections:
            raise JmocFormatError(path, offset, f"section {tag!r} appears twice")
        if method != 0 and method not in _compressors():
            raise JmocFormatError(path, offset + 4, f"section {tag!r}: unknown compression method {method}")
        if stored_len > end - start:
            raise JmocFormatError(path, offset + 5, f"section {tag!r} claims {stored_len} stored bytes, "
                                  f"{end - start} remain")
        if raw_len > MAX_SECTION_BYTES:
            raise JmocFormatError(path, offset + 9, f"section {tag!r} claims {raw_len} raw bytes, "
                                  f"more than the limit of {MAX_SECTION_BYTES}")
        if method != 0 and not _within_expansion(raw_len, stored_len):
            raise JmocFormatError(path, offset + 9, f"section {tag!r} claims {raw_len} raw bytes from {stored_len} "
                                  f"stored, more than 1:{MAX_EXPANSION}: a forged header (a decompression bomb)")
        stored = data[start : start + stored_len]
        if method == 0:
            payload = stored
        else:
            try:
                payload = _bounded_decompress(method, stored, raw_len)
            except Exception:
                raise JmocFormatError(path, start, f"section {tag!r} does not decompress") from None
            if payload is None:
                raise JmocFormatError(path, start, f"section {tag!r}: the compressed stream is incomplete "
                                      "or has bytes after its end")
        if len(payload) != raw_len:
            raise JmocFormatError(path, offset + 9, f"section {tag!r} holds {len(payload)} bytes, header says {raw_len}")
        sections[tag] = (payload, start)
        offset = start + stored_len
    if offset != end:
        raise JmocFormatError(path, offset, f"{end - offset} unexpected bytes after the last section")
    return sections


def replace_section(data: bytes, tag: bytes, payload: bytes) -> bytes:
    """Valid container ``data`` with section ``tag``'s payload replaced (stored in its smallest
    form); every other section copied as stored."""
    records = [(t, *_smallest_form(bytes(payload)), len(payload)) if t == tag else (t, m, stored, raw)
               for t, m, stored, raw in stored_sections(data)]
    return assemble(records, container_version(data))


def section_size(data: bytes, tag: bytes) -> int:
    """Bytes the section ``tag`` takes in container ``data``, its header included (0: none).

    Reads the section headers only, nothing is decompressed: for bytes already validated (a
    file just packed, or one :func:`unpack` accepted)."""
    offset = _FIXED_HEADER
    for _ in range(struct.unpack_from("<H", data, 6)[0]):
        found, _, stored_len, _ = _SECTION_HEADER.unpack_from(data, offset)
        if found == tag:
            return _SECTION_HEADER.size + stored_len
        offset += _SECTION_HEADER.size + stored_len
    return 0


def container_version(data: bytes) -> int:
    """The format version of container bytes that :func:`unpack` accepted."""
    return struct.unpack_from("<H", data, 4)[0]


def _bounded_decompress(method: int, stored: bytes, raw_len: int) -> bytes | None:
    """Decompress at most ``raw_len + 1`` bytes, so a forged header cannot make us allocate more.

    ``None`` when the stream stops short of its end marker or has bytes after it (only checked
    when the output fits ``raw_len``; a longer output is refused by its length).
    """
    if method == 1:
        d = zlib.decompressobj()
        out = d.decompress(stored, raw_len + 1)
        tail = d.unused_data or d.unconsumed_tail
    elif method == 2:
        d = lzma.LZMADecompressor(format=lzma.FORMAT_RAW, filters=_LZMA_FILTERS)
        out = d.decompress(stored, max_length=raw_len + 1)
        tail = d.unused_data
    else:
        d = bz2.BZ2Decompressor()
        out = d.decompress(stored, max_length=raw_len + 1)
        tail = d.unused_data
    if len(out) <= raw_len and (not d.eof or tail):
        return None
    return out


def encode_varints(values: np.ndarray) -> bytes:
    """Zigzag LEB128 bytes of an integer array (any shape; flattened in C order)."""
    v = np.asarray(values, np.int64).reshape(-1)
    z = ((v << 1) ^ (v >> 63)).astype(np.uint64)
    longest = max(1, -(-int(z.max() if len(z) else 0).bit_length() // 7))  # bytes of the longest value
    lengths = np.ones(len(z), np.int64)
    for i in range(1, longest):
        lengths += z >> np.uint64(7 * i) > 0
    starts = np.cumsum(lengths) - lengths
    out = np.empty(int(lengths.sum()), np.uint8)
    # byte position by byte position, not value by value: byte i of each value that long is its
    # i-th 7-bit group, with the continuation bit where more follow
    for i in range(longest):
        at = np.flatnonzero(lengths > i) if i else slice(None)
        group = ((z[at] >> np.uint64(7 * i)) & np.uint64(0x7F)).astype(np.uint8)
        out[starts[at] + i] = group | ((lengths[at] > i + 1).astype(np.uint8) << 7)
    return out.tobytes()


def decode_varints(data: bytes, count: int, path=None, offset: int = 0) -> np.ndarray:
    """Exactly ``count`` integers from zigzag LEB128 ``data`` (all of it must be used).

    ``offset`` is where ``data`` starts in the file, so errors name file offsets. Refused with
    :class:`JmocFormatError`: a count the bytes cannot hold (checked before allocating), a varint
    running past the end, one over 64 bits (more than 10 bytes, or a 10th byte above 1), and
    bytes left over after ``count`` integers.
    """
    count = int(count)
    n = len(data)
    if count < 0:
        raise JmocFormatError(path, offset, f"negative integer count {count}")
    if count > n:
        raise JmocFormatError(path, offset, f"integer stream of {n} bytes cannot hold {count} values")
    if count == 0:
        if n:
            raise JmocFormatError(path, offset, f"{n} bytes left over after 0 integers")
        return np.zeros(0, np.int64)
    # Vectorized: a varint ends at each byte below 0x80; byte k of a varint carries bits 7k..7k+6.
    # Few passes over the stream and few temporaries: each is a fresh allocation of its size.
    raw = np.frombuffer(data, np.uint8)
    short = _short_varints(raw, count)
    if short is not None:
        return short
    ends = np.flatnonzero(raw < 0x80)
    head = ends[:count]
    lengths = np.diff(head, prepend=-1)  # bytes of each of the first `count` varints
    longest = int(lengths.max()) if len(head) else 0
    bad = None
    if longest >= 10:  # more than 10 bytes, or a 10th byte above 1: over 64 bits
        over = (lengths > 10) | ((lengths == 10) & (raw[head] > 1))
        bad = int(np.argmax(over)) if over.any() else None

    def start_of(i: int) -> int:
        return int(ends[i - 1]) + 1 if i else 0

    if len(ends) < count and bad is None:
        # the values before run correctly; the next one runs past the end (or is over 64 bits first)
        first_missing = len(ends)
        start = start_of(first_missing)
        if n - start > 10 or (n - start == 10 and raw[start + 9] > 1):
            raise JmocFormatError(path, offset + start + min(9, n - start - 1), f"malformed integer "
                                  f"{first_missing} in stream: more than 64 bits (it starts at byte {offset + start})")
        raise JmocFormatError(path, offset + n, f"integer stream ends inside value {first_missing} of {count} "
                              f"(it starts at byte {offset + start})")
    if bad is not None:
        start = start_of(bad)
        raise JmocFormatError(path, offset + start + 9, f"malformed integer {bad} in stream: more than 64 bits "
                              f"(it starts at byte {offset + start})")
    stop = int(head[-1]) + 1
    if stop != n:
        raise JmocFormatError(path, offset + stop, f"{n - stop} bytes left over after {count} integers")
    # Most codes are one byte: start from every varint's last byte (its highest 7 bits) and shift
    # in the earlier bytes of the few longer ones, one byte position at a time. Signed 64-bit
    # arithmetic (several times faster in NumPy than unsigned) holds every varint of up to 9 bytes.
    kind = np.uint64 if longest == 10 else np.int64
    x = raw[head].astype(kind)
    if longest > 1:
        longer = np.flatnonzero(lengths > 1)
        x[longer] = _shift_in(raw, head[longer], lengths[longer], x[longer], longest, kind)
    return _unzigzag(x, kind)


def _shift_in(raw: np.ndarray, ends: np.ndarray, lengths: np.ndarray, last: np.ndarray, longest: int, kind) -> np.ndarray:
    """Values of the varints of ``lengths`` bytes ending at ``ends`` in ``raw``, from their last
    bytes ``last`` (as ``kind``), the earlier bytes shifted in one byte position at a time."""
    seven, low = kind(7), kind(0x7F)
    acc = last
    for back in range(1, longest):
        has = lengths > back
        acc[has] = (acc[has] << seven) | (raw[ends[has] - back].astype(kind) & low)
    return acc


def _unzigzag(x: np.ndarray, kind) -> np.ndarray:
    one = kind(1)
    return ((x >> one) ^ (kind(0) - (x & one))).view(np.int64)


def _short_varints(raw: np.ndarray, count: int) -> np.ndarray | None:
    """:func:`decode_varints` of a well-formed stream of ``count`` varints of at most 9 bytes
    that uses every byte; None for any other stream (the general path then decodes it or names
    what is wrong). Finds the few continuation bytes rather than every varint's end: in a code
    section nearly every varint is one byte, so this makes one small index, not one per value."""
    continued = np.flatnonzero(raw >= 0x80)
    if len(continued) != len(raw) - count or (len(continued) and continued[-1] == len(raw) - 1):
        return None  # not exactly `count` varints, or the last byte is not the end of one
    last = raw[raw < 0x80]  # every varint's last byte, in order
    x = _ONE_BYTE_VALUES[last]  # the value of each one-byte varint (a table: NumPy shifts int64 slowly)
    if not len(continued):
        return x
    # runs of consecutive continuation bytes: each run and the byte after it are one varint
    breaks = np.flatnonzero(np.diff(continued) != 1)
    run_last = np.append(breaks, len(continued) - 1)  # index into `continued` of each run's last byte
    run_first = np.concatenate([[0], breaks + 1])
    lengths = run_last - run_first + 2  # bytes of each longer varint
    if int(lengths.max()) > 9:
        return None  # 10 bytes: the general path checks the 64th bit
    ends = continued[run_last] + 1
    which = ends - (run_last + 1)  # the varint's index: its end less the continuation bytes before it
    x[which] = _unzigzag(_shift_in(raw, ends, lengths, last[which].astype(np.int64), int(lengths.max()), np.int64),
                         np.int64)
    return x


#: The zigzag value of each one-byte varint (bytes 0 to 127).
_ONE_BYTE_VALUES = _unzigzag(np.arange(128, dtype=np.int64), np.int64)
