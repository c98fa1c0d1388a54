"""Motion libraries: many clips in one ``.jmlib`` file, each readable and decodable on its own.

A library holds ``.jmoc`` files as :func:`jaxmoc.compress` (or a pack's shared-model encoder)
wrote them, less the sections clips share: the skeleton section, shared by the clips of one
skeleton, and the pose-model section of clips encoded with a library's shared model (format
version 3, see :mod:`jaxmoc.codec.model`). A reader opens the footer and the index, then reads a
clip's bytes (and its skeleton's and model's) by their offsets: no other byte of the file. The
``.jmoc`` it rebuilds is byte for byte the one it was given (checked when the library is
written), so a clip decodes exactly as that file would.

Layout (integers little-endian)::

    offset   size  field
    0        8     magic b"JMLIB\\r\\n\\x1a"
    8        2     format version: 2 with shared models, else 1 (as libraries were before them)
    10       6     reserved, zero
    16       ...   blobs, each a ``.jmoc`` container (jaxmoc.bitstream): every distinct skeleton
                   (one ``SKEL`` section) and shared model (one ``MODL`` section), each where the
                   first clip using it comes, then the clip (its sections less those)
    I        L     the index: zlib-compressed JSON (below)
    end-56   8     I, the index's offset
    end-48   8     L, its length
    end-40   32    SHA-256 of the index bytes
    end-8    8     magic b"JMLIBEND"

The index: ``{"format": 1 or 2, "skeletons": [{"offset", "length", "crc32"}], "models": [the same, version 2],
"clips": [{"name", "source", "format", "representation", "frames", "frame_time", "skeleton",
"skeleton_at", "model", "model_at", "offset", "length", "crc32"}]}``; ``skeleton`` is an index
into ``skeletons`` and ``skeleton_at`` the position of the ``SKEL`` section among the clip's
sections; ``model`` an index into ``models`` and ``model_at`` its section's position (both
absent where the clip's model is its own). Every blob's SHA-256 is in the index (``"sha256"``, hex;
libraries before it hold only ``"crc32"``, which, a blob being a container that ends in its own
CRC-32, is the same constant for every blob and binds nothing), so a corrupt clip, or an entry
pointing at another clip's bytes, is refused by name while the others read; a clip's frames,
format and representation are checked against its own header when it is checked or decoded.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
import struct
import re
import threading
import unicodedata
import zlib
from pathlib import Path

from .bitstream import assemble, container_version, stored_sections
from .errors import UNSHOWN_BEYOND_C0, JaxmocError, JmocFormatError

__all__ = ["Library", "write_library", "library_bytes", "LIBRARY_VERSION", "MAGIC", "FOOTER_MAGIC"]

MAGIC = b"JMLIB\r\n\x1a"
FOOTER_MAGIC = b"JMLIBEND"
LIBRARY_VERSION = 2
#: Library versions this module reads.
LIBRARY_VERSIONS = (1, 2)
_HEADER = struct.Struct("<8sH6x")
_FOOTER = struct.Struct("<QQ32s8s")
#: The largest index a reader accepts (about 200 bytes a clip: a million clips).
MAX_INDEX_BYTES = 1 << 28
SKEL = b"SKEL"
MODL = b"MODL"


#: What no clip name holds: path separators, controls (C0, C1), line separators, bidirectional overrides.
_NOT_IN_NAMES = re.compile("[/\\\\\x00-\x1f" + UNSHOWN_BEYOND_C0 + "]")


def check_clip_name(name) -> str | None:
    """Why ``name`` cannot name a clip (it becomes a file name when unpacked), or None. Two names
    that are one as a case-blind, normalizing disk sees them (:func:`name_key`) cannot be two clips."""
    if not isinstance(name, str) or not name or name in (".", ".."):
        return f"clip name {name!r} is empty or a folder's"
    if _NOT_IN_NAMES.search(name):
        return f"clip name {ascii(name)} holds a path separator or a control character"
    return None


def name_key(name: str) -> str:
    """What two clip names must not share: a case-blind disk would unpack both to one file."""
    return unicodedata.normalize("NFC", name).casefold()


def _digest(data: bytes) -> int:
    """A blob's CRC-32 in the index, as libraries have always stored it. A blob is a container
    that ends in its own CRC-32, so this is the same constant for every blob: it binds nothing.
    Kept so that older readers read new libraries; :func:`_sha256` is what binds an entry to its bytes."""
    return zlib.crc32(data)


def _sha256(data: bytes) -> str:
    """A blob's SHA-256 in the index (hex): an entry pointing at another clip's bytes is refused."""
    return hashlib.sha256(data).hexdigest()


#: A valid index inflates about 5 to 10 times; one inflating more than this is refused (a bomb).
MAX_INDEX_EXPANSION = 64


def library_bytes(clips) -> bytes:
    """The ``.jmlib`` bytes of ``clips``, ``[(name, source name, .jmoc bytes), ...]`` in the order
    given (names must differ). Each clip is checked: its container and header valid, and the
    ``.jmoc`` rebuilt from the library identical to the one given."""
    from .codec import read_sections

    out = bytearray(_HEADER.pack(MAGIC, LIBRARY_VERSION))
    shared: dict[bytes, list[dict]] = {SKEL: [], MODL: []}  # blobs of each shared kind, in order
    by_record: dict[tuple, tuple] = {}  # a shared section as stored -> (its index among its kind, its blob)
    entries = []
    seen = set()
    for name, source, data in clips:
        if (why := check_clip_name(name)) is not None:
            raise JaxmocError(f"{source}: {why}")
        if name_key(name) in seen:  # a case-blind disk would unpack both to one file
            raise JaxmocError(f"{source}: a second clip named {name!r}; every clip of a library needs its own name")
        seen.add(name_key(name))
        _, meta = read_sections(data, source)
        records = stored_sections(data, source)  # sections as stored: copied, never recompressed
        tags = [record[0] for record in records]
        places = {}
        for tag in (SKEL, MODL):
            if tag not in tags:
                continue
            record = records[tags.index(tag)]
            if record not in by_record:
                blob = assemble([record], 1)
                by_record[record] = (len(shared[tag]), blob)
                shared[tag].append({"offset": len(out), "length": len(blob), "crc32": _digest(blob),
                                    "sha256": _sha256(blob)})
                out += blob
            places[tag] = (by_record[record][0], tags.index(tag))
        blob = assemble([r for r in records if r[0] not in places], container_version(data))
        entry = {"name": name, "source": source, "format": meta["format"], "representation": meta["representation"],
                 "frames": int(meta["frames"]), "frame_time": float(meta["frame_time"]),
                 "skeleton": places[SKEL][0], "skeleton_at": places[SKEL][1],
                 "offset": len(out), "length": len(blob), "crc32": _digest(blob), "sha256": _sha256(blob)}
        if MODL in places:  # absent: the clip's model is its own
            entry["model"], entry["model_at"] = places[MODL]
        if _rebuilt(blob, [(at, by_record[records[at]][1]) for _, at in places.values()], source) != bytes(data):
            raise JaxmocError(f"{source}: its .jmoc does not rebuild byte for byte from a library; "
                              "re-compress it with this version of jaxmoc")
        entries.append(entry)
        out += blob
    # a library without shared models is written as version 1, which older readers read too
    version = LIBRARY_VERSION if shared[MODL] else 1
    index = {"format": version, "skeletons": shared[SKEL], "clips": entries}
    if shared[MODL]:
        index["models"] = shared[MODL]
    index = zlib.compress(json.dumps(index, separators=(",", ":"), ensure_ascii=False).encode("utf-8"), 9)
    out[8:10] = struct.pack("<H", version)
    offset = len(out)
    out += index
    out += _FOOTER.pack(offset, len(index), hashlib.sha256(index).digest(), FOOTER_MAGIC)
    return bytes(out)


def write_library(path, clips, force: bool = False, inputs=()) -> int:
    """Write :func:`library_bytes` of ``clips`` to ``path`` atomically; returns its size."""
    from .io import atomic_write

    data = library_bytes(clips)
    atomic_write(path, data, force, inputs=inputs)
    return len(data)


def _rebuilt(blob: bytes, inserts: list[tuple[int, bytes]], where) -> bytes:
    """The ``.jmoc`` of a clip blob with each shared blob's one section put back at its position
    (``inserts``: ``(position, blob)``; the stored bytes are copied: nothing is recompressed)."""
    records = stored_sections(blob, where)
    for at, shared_blob in sorted(inserts):
        section = stored_sections(shared_blob, where)
        tag = section[0][0] if len(section) == 1 else None
        if tag not in (SKEL, MODL):
            raise JmocFormatError(where, None, "a shared blob of the clip holds no skeleton or model section")
        if not 0 <= at <= len(records) or any(r[0] == tag for r in records):
            raise JmocFormatError(where, None, f"the index puts its {tag.decode()} section at {at} of {len(records)}")
        records.insert(at, section[0])
    return assemble(records, container_version(blob))


@dataclasses.dataclass(frozen=True)
class ClipInfo:
    """One clip's index entry: ``frames`` at ``frame_time`` seconds, its source file's name and
    format (``"bvh"`` or ``"asf"``), representation, and where its bytes are."""

    name: str
    source: str
    format: str
    representation: str
    frames: int
    frame_time: float
    skeleton: int
    offset: int
    length: int
    skeleton_at: int = dataclasses.field(default=0, repr=False)  # the SKEL section's place among the clip's
    crc32: int = dataclasses.field(default=0, repr=False)
    #: the shared pose model the clip uses (an index among the library's), or None: its own
    model: int | None = None
    model_at: int = dataclasses.field(default=0, repr=False)
    #: the blob's SHA-256 (hex); None in libraries written before it was stored
    sha256: str | None = dataclasses.field(default=None, repr=False)

    @property
    def frame_rate(self) -> float:
        return 1.0 / self.frame_time


class Library:
    """A read-only ``.jmlib`` library: ``names``, ``info(name)``, ``lib[name]`` (a decoded
    :class:`~jaxmoc.skeleton.Motion`), ``decode(name, frames=(a, b))`` for a window, and
    ``jmoc(name)`` for the clip's ``.jmoc`` bytes.

    Opening reads the footer and the index only; each clip read reads its own bytes and its
    skeleton's (and its shared model's), nothing else, so a library serves as the data source of a training loop without
    unpacking it. ``source`` is a path or a binary file object with ``seek`` and ``read``.
    Corrupt or truncated libraries raise :class:`~jaxmoc.errors.JmocFormatError` naming the byte
    offset (and the clip, for a clip's bytes); a corrupt clip leaves the others readable.
    """

    def __init__(self, source):
        if isinstance(source, (str, os.PathLike)):
            from .io import check_input

            self.path = check_input(source)
            self._file = open(self.path, "rb")
            self._owned = True
        else:
            self.path, self._file, self._owned = None, source, False
        self._label = str(self.path) if self.path is not None else "<library>"
        self._fd = self._file.fileno() if self._owned and hasattr(os, "pread") else None
        self._lock = threading.Lock()
        self._clip_set = None
        try:
            self._read_index()
        except BaseException:
            self.close()
            raise

    # -- reading -------------------------------------------------------------------------------

    def _fail(self, offset: int | None, message: str):
        raise JmocFormatError(self._label, offset, message)

    def _read_at(self, offset: int, length: int) -> bytes:
        if self._fd is not None:  # positioned reads: no shared offset, so threads and forks may read at once
            data = os.pread(self._fd, length, offset)
        else:
            with self._lock:
                self._file.seek(offset)
                data = self._file.read(length)
        if len(data) != length:
            self._fail(offset + len(data), f"truncated: {length} bytes expected at byte {offset}, the file ends first")
        return data

    def _read_index(self) -> None:
        size = os.fstat(self._fd).st_size if self._fd is not None else self._file.seek(0, io.SEEK_END)
        if size < _HEADER.size + _FOOTER.size:
            self._fail(0 if size == 0 else size, "too short for a .jmlib header and footer: truncated, or not a library")
        magic, version = _HEADER.unpack(self._read_at(0, _HEADER.size))
        if magic != MAGIC:
            self._fail(0, "wrong magic bytes: not a .jmlib library")
        if version not in LIBRARY_VERSIONS:
            self._fail(8, f"library format version {version} is not supported (this jaxmoc reads "
                          f"{', '.join(map(str, LIBRARY_VERSIONS))}); upgrade jaxmoc to read it")
        footer_at = size - _FOOTER.size
        offset, length, digest, end = _FOOTER.unpack(self._read_at(footer_at, _FOOTER.size))
        if end != FOOTER_MAGIC:
            self._fail(footer_at, "no library footer at the end: the file is truncated or corrupt")
        if not (_HEADER.size <= offset and offset + length == footer_at and length <= MAX_INDEX_BYTES):
            self._fail(footer_at, f"the footer's index range {offset}..{offset + length} does not end at the footer")
        raw = self._read_at(offset, length)
        if hashlib.sha256(raw).digest() != digest:
            self._fail(offset, "the index is corrupt (checksum mismatch)")
        try:
            inflate = zlib.decompressobj()
            limit = min(MAX_INDEX_BYTES, max(1 << 20, MAX_INDEX_EXPANSION * len(raw)))
            text = inflate.decompress(raw, limit)
            if inflate.unconsumed_tail:
                raise ValueError(f"the index inflates past {limit} bytes, {MAX_INDEX_EXPANSION} times its "
                                 "size: a forged index")
            if not inflate.eof:
                raise ValueError("the index is incomplete")
            index = json.loads(text.decode("utf-8"))
            def blobs(entries):
                return [(_whole(s["offset"], _HEADER.size, offset), _whole(s["length"], 1, offset),
                         _whole(s["crc32"], 0, 2**32 - 1), _hex_digest(s.get("sha256"))) for s in entries]

            self._skeletons = blobs(index["skeletons"])
            self._models = blobs(index["models"]) if version >= 2 else []
            clips = [ClipInfo(_text(c["name"]), _text(c["source"]), _text(c["format"]), _text(c["representation"]),
                              _whole(c["frames"], 1, 2**31), _positive(c["frame_time"]),
                              _whole(c["skeleton"], 0, len(self._skeletons) - 1),
                              _whole(c["offset"], _HEADER.size, offset), _whole(c["length"], 1, offset),
                              _whole(c["skeleton_at"], 0, 64), _whole(c["crc32"], 0, 2**32 - 1),
                              *((None, 0) if version < 2 or c.get("model") is None else
                                (_whole(c["model"], 0, len(self._models) - 1), _whole(c["model_at"], 0, 64))),
                              _hex_digest(c.get("sha256")))
                     for c in index["clips"]]
        except (ValueError, KeyError, TypeError, AttributeError, IndexError, OverflowError, RecursionError,
                zlib.error) as e:
            self._fail(offset, f"the index does not parse ({type(e).__name__}: {e})")
        for c in clips:
            if (why := check_clip_name(c.name)) is not None:
                self._fail(offset, f"the index's {why}")
            ranges = [(c.offset, c.length), self._skeletons[c.skeleton][:2]]
            if c.model is not None:
                ranges.append(self._models[c.model][:2])
                if c.model_at == c.skeleton_at:
                    self._fail(offset, f"the index puts clip {c.name!r}'s skeleton and model at one position")
            if any(o + n > offset for o, n in ranges):
                self._fail(offset, f"the index places clip {c.name!r} outside the library's blobs")
        self._clips = {c.name: c for c in clips}
        self._keys = {name_key(c.name): c.name for c in clips}
        if len(self._keys) != len(clips):
            self._fail(offset, "the index names a clip twice (perhaps in two Unicode spellings, or cases)")

    def _blob(self, offset: int, length: int, checksum: int, sha256: str | None, what: str) -> bytes:
        data = self._read_at(offset, length)
        if _digest(data) != checksum or (sha256 is not None and _sha256(data) != sha256):
            self._fail(offset, f"{what} (bytes {offset}..{offset + length}) is corrupt (checksum mismatch); "
                               "the other clips are unaffected")
        return data

    # -- the public face -------------------------------------------------------------------------

    @property
    def names(self) -> list[str]:
        """The clips' names, in the library's order."""
        return list(self._clips)

    def __len__(self) -> int:
        return len(self._clips)

    def __iter__(self):
        return iter(self._clips)

    def __contains__(self, name) -> bool:
        return name in self._clips

    def info(self, name: str) -> ClipInfo:
        """Clip ``name``'s entry (found in any Unicode spelling of the name: NFC or NFD)."""
        try:
            return self._clips[name] if name in self._clips else self._clips[self._keys[name_key(name)]]
        except (KeyError, TypeError, AttributeError):
            raise JaxmocError(f"{self._label}: no clip named {name!r} (it holds {len(self)}; `jaxmoc ls` lists them)") from None

    def jmoc(self, name: str) -> bytes:
        """The clip's ``.jmoc`` bytes, as its single-file compression wrote them."""
        c = self.info(name)
        blob = self._blob(c.offset, c.length, c.crc32, c.sha256, f"clip {name!r}")
        inserts = [(c.skeleton_at, self._blob(*self._skeletons[c.skeleton], f"the skeleton of clip {name!r}"))]
        if c.model is not None:
            inserts.append((c.model_at, self._blob(*self._models[c.model], f"the pose model of clip {name!r}")))
        return _rebuilt(blob, inserts, f"{self._label} (clip {name!r})")

    def _check_entry(self, c: ClipInfo, meta: dict) -> None:
        """Refuse a clip whose header (``meta``, as its decode read it) says other than its index
        entry: frames, format, representation."""
        said = {"frames": c.frames, "format": c.format, "representation": c.representation}
        found = {"frames": meta["frames"], "format": meta["format"], "representation": meta["representation"]}
        for key in said:
            if said[key] != found[key]:
                self._fail(c.offset, f"the index says clip {c.name!r} has {key} {said[key]!r}, its bytes "
                                     f"{found[key]!r}: the index does not match the clip")

    def check(self, name: str) -> None:
        """Check clip ``name`` as a decode would (its bytes, index entry, header and codes), without
        decoding it: what ``unpack`` does for every clip before it writes any."""
        from .codec import validate

        _, meta = validate(self.jmoc(name), f"{self._label} (clip {name!r})")
        self._check_entry(self.info(name), meta)

    def decode(self, name: str, frames: tuple[int, int] | None = None):
        """The clip decoded (:class:`~jaxmoc.codec.Decoded`), or frames ``a .. b-1`` of it."""
        from .codec import decode

        decoded = decode(self.jmoc(name), f"{self._label} (clip {name!r})", frames=frames)
        self._check_entry(self.info(name), decoded.meta)
        return decoded

    def __getitem__(self, name: str):
        return self.decode(name).motion

    def clip_set(self):
        """Every clip, ready for batch decoding (:class:`jaxmoc.batch.ClipSet`; read and
        dequantized on the first call, then kept: about 0.4 KB a frame for 31 joints)."""
        if self._clip_set is None:
            from .batch import ClipSet

            names = self.names
            self._clip_set = ClipSet([self.jmoc(n) for n in names], [f"{self._label} (clip {n!r})" for n in names])
        return self._clip_set

    def windows(self, names, starts, length: int, *, positions: bool = False) -> dict:
        """Frames ``[starts[i], starts[i] + length)`` of clips ``names[i]``, decoded in one call per
        skeleton structure (error-bounded clips; PGA/IK clips are decoded whole once, then cut):
        ``{"rotations" (B, T, J, 4), "root" (B, T, 3), "translations" (B, T, A, 3), "positions"
        (B, T, M, 3) with positions, "frames", "clip", "start"}`` as :mod:`jaxmoc.batch` describes,
        ``"clip"`` holding indices into :attr:`names`."""
        index = {n: i for i, n in enumerate(self.names)}
        clips = [index[self.info(n).name] for n in names]  # an unknown name: one line saying which
        return self.clip_set().windows(clips, starts, length, positions)

    def close(self) -> None:
        if self._owned and self._file is not None:
            self._file.close()
        self._file = self._fd = None

    def __enter__(self) -> "Library":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _whole(value, low: int, high: int) -> int:
    """An index integer: a JSON integer (not a bool, a float or a string) in ``[low, high]``."""
    if type(value) is not int or not low <= value <= high:
        raise ValueError(f"{value!r} is not a whole number in {low}..{high}")
    return value


def _hex_digest(value) -> str | None:
    """An index's SHA-256 field: 64 lowercase hex digits, or None where absent (older libraries)."""
    if value is not None and not (isinstance(value, str) and re.fullmatch("[0-9a-f]{64}", value)):
        raise ValueError(f"{value!r} is not a SHA-256 digest")
    return value


def _positive(value) -> float:
    if type(value) not in (int, float) or not (value > 0 and value < float("inf")):
        raise ValueError(f"{value!r} is not a positive number")
    return float(value)


def _text(value) -> str:
    if not isinstance(value, str):
        raise ValueError(f"{value!r} is not text")
    return value


def clip_name(path) -> str:
    """A clip's name in a library: its file's name less the suffix, in Unicode NFC."""
    return unicodedata.normalize("NFC", Path(path).stem)
