"""The ``.jmoc`` container: framing, integer streams, lossless compression, validation.

Layout (all integers little-endian)::

    offset  size  field
    0       4     magic b"JMOC"
    4       2     format version (1)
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
import lzma
import struct
import zlib

import numpy as np

from .errors import JmocFormatError

__all__ = ["MAGIC", "VERSION", "pack", "unpack", "encode_varints", "decode_varints", "MAX_SECTION_BYTES"]

MAGIC = b"JMOC"
VERSION = 1
MAX_SECTION_BYTES = 1 << 28
_LZMA_FILTERS = [{"id": lzma.FILTER_LZMA2, "preset": 9 | lzma.PRESET_EXTREME}]
_SECTION_HEADER = struct.Struct("<4sBII")


def _compressors():
    return {
        1: (lambda b: zlib.compress(b, 9), zlib.decompress),
        2: (lambda b: lzma.compress(b, format=lzma.FORMAT_RAW, filters=_LZMA_FILTERS),
            lambda b: lzma.decompress(b, format=lzma.FORMAT_RAW, filters=_LZMA_FILTERS)),
        3: (lambda b: bz2.compress(b, 9), bz2.decompress),
    }


def pack(sections: list[tuple[bytes, bytes]]) -> bytes:
    """Container bytes of ``[(tag, payload), ...]``; each payload stored in its smallest form."""
    out = bytearray(MAGIC + struct.pack("<HH", VERSION, len(sections)))
    for tag, payload in sections:
        if len(tag) != 4:
            raise ValueError("section tags are 4 bytes")
        method, stored = 0, payload
        for m, (compress, _) in _compressors().items():
            candidate = compress(payload)
            if len(candidate) < len(stored):
                method, stored = m, candidate
        out += _SECTION_HEADER.pack(tag, method, len(stored), len(payload)) + stored
    out += struct.pack("<I", zlib.crc32(bytes(out)))
    return bytes(out)


def unpack(data: bytes, path=None) -> dict[bytes, tuple[bytes, int]]:
    """``{tag: (payload, offset of the section)}`` of a container, validating everything."""
    if len(data) == 0:
        raise JmocFormatError(path, 0, "empty file: not a .jmoc file")
    if len(data) < 12 or data[:4] != MAGIC:
        raise JmocFormatError(path, 0, "wrong magic bytes: not a .jmoc file")
    version, count = struct.unpack_from("<HH", data, 4)
    if version != VERSION:
        raise JmocFormatError(path, 4, f"format version {version} is not supported (this jaxmoc reads {VERSION}); "
                              "upgrade jaxmoc to read it" if version > VERSION else f"unknown format version {version}")
    (crc,) = struct.unpack_from("<I", data, len(data) - 4)
    if zlib.crc32(data[:-4]) != crc:
        raise JmocFormatError(path, len(data) - 4, "checksum mismatch: the file is corrupt or truncated")
    sections: dict[bytes, tuple[bytes, int]] = {}
    offset = 8
    end = len(data) - 4
    for _ in range(count):
        if offset + _SECTION_HEADER.size > end:
            raise JmocFormatError(path, offset, "truncated section header")
        tag, method, stored_len, raw_len = _SECTION_HEADER.unpack_from(data, offset)
        start = offset + _SECTION_HEADER.size
        if stored_len > end - start or raw_len > MAX_SECTION_BYTES:
            raise JmocFormatError(path, offset, f"section {tag!r} claims {stored_len} bytes, {end - start} remain")
        stored = data[start : start + stored_len]
        if method == 0:
            payload = stored
        elif method in _compressors():
            try:
                payload = _bounded_decompress(method, stored, raw_len)
            except Exception:
                raise JmocFormatError(path, start, f"section {tag!r} does not decompress") from None
        else:
            raise JmocFormatError(path, offset + 4, f"unknown compression method {method}")
        if len(payload) != raw_len:
            raise JmocFormatError(path, offset, f"section {tag!r} holds {len(payload)} bytes, header says {raw_len}")
        if tag in sections:
            raise JmocFormatError(path, offset, f"section {tag!r} appears twice")
        sections[tag] = (payload, start)
        offset = start + stored_len
    if offset != end:
        raise JmocFormatError(path, offset, f"{end - offset} unexpected bytes after the last section")
    return sections


def _bounded_decompress(method: int, stored: bytes, raw_len: int) -> bytes:
    """Decompress at most ``raw_len + 1`` bytes, so a forged header cannot make us allocate more."""
    if method == 1:
        d = zlib.decompressobj()
        out = d.decompress(stored, raw_len + 1)
    elif method == 2:
        d = lzma.LZMADecompressor(format=lzma.FORMAT_RAW, filters=_LZMA_FILTERS)
        out = d.decompress(stored, max_length=raw_len + 1)
    else:
        d = bz2.BZ2Decompressor()
        out = d.decompress(stored, max_length=raw_len + 1)
    return out


def encode_varints(values: np.ndarray) -> bytes:
    """Zigzag LEB128 bytes of an integer array (any shape; flattened in C order)."""
    v = np.asarray(values, np.int64).reshape(-1)
    z = ((v << 1) ^ (v >> 63)).astype(np.uint64)
    out = bytearray()
    for x in z.tolist():
        while x >= 0x80:
            out.append((x & 0x7F) | 0x80)
            x >>= 7
        out.append(x)
    return bytes(out)


def decode_varints(data: bytes, count: int, path=None, offset: int = 0) -> np.ndarray:
    """Exactly ``count`` integers from zigzag LEB128 ``data`` (all of it must be used)."""
    out = np.empty(count, np.int64)
    i = 0
    pos = 0
    n = len(data)
    while i < count:
        shift = 0
        x = 0
        while True:
            if pos >= n:
                raise JmocFormatError(path, offset + pos, f"integer stream ends after {i} of {count} values")
            b = data[pos]
            pos += 1
            x |= (b & 0x7F) << shift
            if b < 0x80:
                break
            shift += 7
            if shift > 63:
                raise JmocFormatError(path, offset + pos, "malformed integer in stream")
        out[i] = (x >> 1) ^ -(x & 1)
        i += 1
    if pos != n:
        raise JmocFormatError(path, offset + pos, f"{n - pos} bytes left over after {count} integers")
    return out
