"""What entropy coders give on error-bounded files' integer codes (the CODE section).

    pip install constriction   # not a jaxmoc dependency: only this measurement uses it
    python benchmarks/entropy_coders.py

For the bundled walk and the 05_20 modern dance at E = 0.1, 1 and 5 cm, the CODE section's size
with: the container's coder (zigzag varints, then the smallest of zlib, LZMA2 and bzip2: what
jaxmoc writes); a ``constriction`` range coder with one quantized Laplace model per block (a
track's coarsest samples as first differences, or a track's details at one level; scale and range
in 2 side bytes a block); and the ideal code length of a zero-flag + geometric-magnitude + sign
model per block, with the zero flag conditioned on the coarser level's coefficient (side
information not counted: about 2-3 bytes a block, 320 blocks). Writes
``benchmarks/results/entropy_coders.md``.
"""

from __future__ import annotations


import numpy as np

from paths import DATA, ROOT


def blocks_of(data: bytes):
    from jaxmoc.bitstream import decode_varints
    from jaxmoc.codec import read_sections
    from jaxmoc.codec.bounded import read_bounded

    sections, meta = read_sections(data)
    layout = read_bounded(sections, meta).layout
    raw = sections[b"CODE"][0]
    _, _, tracks = layout.unflatten(decode_varints(raw, layout.count()))
    return raw, tracks, layout.levels


def container_bytes(raw: bytes) -> int:
    from jaxmoc.bitstream import pack

    return len(pack([(b"CODE", raw)])) - 25  # the section's stored bytes alone (8 + 13 + 4 framing)


def laplace_bytes(tracks, levels) -> int | None:
    try:
        import constriction
    except ImportError:
        return None
    encoder = constriction.stream.queue.RangeEncoder()
    side = 0
    blocks = [np.concatenate([c[:1], np.diff(c, axis=0)]) for c, _ in tracks]
    blocks += [d[level] for level in range(levels) for _, d in tracks]
    for block in blocks:
        x = np.asarray(block, np.int64).reshape(-1)
        side += 2
        if not x.size:
            continue
        scale = max(float(np.mean(np.abs(x))), 2.0 ** -4)
        scale = 2.0 ** (round(8 * np.log2(scale)) / 8)
        bound = 1 << int(np.ceil(np.log2(float(np.abs(x).max()) + 1)))
        model = constriction.stream.model.QuantizedLaplace(-bound, bound, 0.0, scale)
        encoder.encode(x.astype(np.int32), model)
    return 4 * len(encoder.get_compressed()) + side + 8


def zero_geometric_bits(tracks, levels) -> float:
    def flag(k, n):
        return 0.0 if n == 0 or k in (0, n) else -(k * np.log2(k / n) + (n - k) * np.log2(1 - k / n))

    def magnitudes(m):
        if m.size == 0 or (m - 1).mean() == 0:
            return float(m.size)  # sign bits only
        p = 1 / (1 + (m - 1).mean())
        return -(np.log2(p) * m.size + np.log2(1 - p) * (m - 1).sum()) + m.size

    bits = 0.0
    for c, d in tracks:
        x = np.concatenate([c[:1], np.diff(c, axis=0)]).ravel()
        bits += flag(np.count_nonzero(x), x.size) + magnitudes(np.abs(x[x != 0]))
        for level in range(levels):
            x = d[level]
            parent = np.zeros(x.shape, bool) if level == 0 else (d[level - 1] != 0)[
                np.minimum(np.arange(x.shape[0]), d[level - 1].shape[0] - 1)]
            for context in (False, True):
                sel = x[parent == context]
                bits += flag(np.count_nonzero(sel), sel.size)
            bits += magnitudes(np.abs(x[x != 0]))
    return bits


def main():
    import jaxmoc
    from jaxmoc.codec import BoundedSettings, encode_bounded

    jaxmoc.enable_compilation_cache()
    lines = ["# Entropy coders on error-bounded CODE sections (`python benchmarks/entropy_coders.py`)", "",
             "| clip | E cm | varints + best of zlib/LZMA2/bzip2 (written) | range coder, Laplace per block | "
             "zero flag + geometric, ideal, no side info |", "|---|---|---|---|---|"]
    for name, path in (("131_02 walk", jaxmoc.sample_path("walk")), ("05_20 dance", DATA / "bvh/05_20_mb.bvh")):
        motion = jaxmoc.load(path)
        for bound in (0.1, 1.0, 5.0):
            raw, tracks, levels = blocks_of(encode_bounded(motion, BoundedSettings(bound)).data)
            lap = laplace_bytes(tracks, levels)
            lines.append(f"| {name} | {bound:g} | {container_bytes(raw)} | {'—' if lap is None else lap} | "
                         f"{zero_geometric_bits(tracks, levels) / 8:.0f} |")
            print(lines[-1], flush=True)
    (ROOT / "benchmarks" / "results" / "entropy_coders.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
