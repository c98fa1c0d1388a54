"""Training the pose model on the decoded distortion: what the gradient steps buy in real files.

    python benchmarks/research_training.py [--steps 10 20 40] [--k 12]

Trains on every 8th frame of the bundled walk (131_02, frame 0 left out), then encodes whole clips
with the plain PGA basis and with the trained model (same settings, same k) and decodes them with the
codec's own decoder: the training clip, and CMU 131_01 (same skeleton) coded with 131_02's models.
Prints a Markdown table and writes ``benchmarks/results/research_training.md``.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

import jaxmoc
from jaxmoc import research
from jaxmoc.codec import CodecSettings, decode, encode
from jaxmoc.metrics import distortion

DATA = Path(os.environ.get("JAXMOC_DATA", Path(__file__).resolve().parents[2] / "shared" / "data" / "cmu"))
RESULTS = Path(__file__).resolve().parent / "results" / "research_training.md"


def round_trip(clip, settings, model):
    data = encode(clip, settings, full_model=model).data
    return len(data), distortion(jaxmoc.global_positions(clip), jaxmoc.global_positions(decode(data).motion))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, nargs="+", default=[10, 20, 40])
    parser.add_argument("--k", type=int, default=12)
    args = parser.parse_args()
    jaxmoc.enable_compilation_cache()
    walk = jaxmoc.load(jaxmoc.sample_path("walk"))
    other = jaxmoc.load(DATA / "bvh" / "131_01_max.bvh")
    settings = CodecSettings(geodesics=args.k)
    frames = np.arange(4, walk.num_frames, 8)[:128]
    model, problem, t0 = research.training_problem(walk, settings, frames)
    start = time.perf_counter()
    research.distortion_and_gradient(research.parameters_of(model), model, problem, t0)
    first_s = time.perf_counter() - start
    plain_walk, plain_other = round_trip(walk, settings, model), round_trip(other, settings, model)
    own_other = round_trip(other, settings, None)
    lines = [f"k = {args.k}, {len(frames)} training frames of 131_02; first gradient call {first_s:.1f} s "
             "(tracing, and compiling or loading from the cache). Decoded d: the codec's own decoder, whole clip.", "",
             "| steps | training d (converged decode, training frames) | train s | 131_02 bytes, d | 131_01 bytes, d |",
             "|---|---|---|---|---|",
             f"| 0 (PGA basis) | — | — | {plain_walk[0]}, {plain_walk[1]:.3f} | {plain_other[0]}, {plain_other[1]:.3f} |"]
    trained, t, done = model, t0, 0
    for steps in sorted(args.steps):
        start = time.perf_counter()
        trained, t, log = research.train(trained, problem, t, steps=steps - done)
        elapsed = time.perf_counter() - start
        done = steps
        walk_row, other_row = round_trip(walk, settings, trained), round_trip(other, settings, trained)
        lines.append(f"| {steps} | {log.distortions[0]:.3f} → {log.distortions[-1]:.3f} | {elapsed:.1f} | "
                     f"{walk_row[0]}, {walk_row[1]:.3f} | {other_row[0]}, {other_row[1]:.3f} |")
    lines += ["", f"131_01 with its own PGA fit: {own_other[0]} bytes, d = {own_other[1]:.3f}."]
    text = "\n".join(lines) + "\n"
    print(text)
    RESULTS.write_text(text)


if __name__ == "__main__":
    main()
