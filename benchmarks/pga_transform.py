"""The PGA model as a transform for error-bounded coding (issue 12, item 2), against direct coding.

    python benchmarks/pga_transform.py

For the walk 131_02 and the dance 05_20 at E = 0.1, 1 and 5 cm: the per-joint steps an
error-bounded file chose (plain rounding, so both sides round the same way), then the CODE bytes
(varints + the container's best coder) of

* **direct**: every joint's local rotation track and the root position through their pyramids,
  as the error-bounded files code them;
* **PGA + residuals**: the k geodesic coordinates of the inner joints as Euclidean tracks (step
  ``COORDINATE_STEP`` rad), each inner joint's residual rotation over the decoded PGA pose
  (``pose⁻¹ q``, closed loop: over the pose the quantized coordinates give) with that joint's
  step, so the per-frame rotation error is that of direct coding, and the root coded directly;
  the model itself (mean and geodesics at 16 bits a value) listed beside it.

Writes ``benchmarks/results/pga_transform.md``.
"""

from __future__ import annotations


import numpy as np

from paths import DATA, ROOT
CLIPS = (("131_02 walk", "bvh/131_02_max.bvh"), ("05_20 dance", "bvh/05_20_mb.bvh"))
BOUNDS = (0.1, 1.0, 5.0)
GEODESICS = (4, 8, 16)
COORDINATE_STEPS = (0.005, 0.05)


def code_bytes(codes) -> int:
    """Stored bytes of a CODE section holding ``codes`` (a list of integer arrays)."""
    from jaxmoc.bitstream import encode_varints, pack

    flat = np.concatenate([np.asarray(c, np.int64).ravel() for c in codes])
    return len(pack([(b"CODE", encode_varints(flat))])) - 25  # the section's stored bytes (8 + 13 + 4 framing)


def pyramid_codes(samples, levels, space, step):
    from jaxmoc.pyramid import analyze

    _, (coarse, details) = analyze(np.asarray(samples, np.float64), levels, space, coarse_step=step, detail_step=step)
    return [coarse, *details]


def main():
    import jax.numpy as jnp

    import jaxmoc
    from jaxmoc import quaternions as quat
    from jaxmoc.codec import BoundedSettings, encode_bounded, read_sections
    from jaxmoc.pga import PoseModel
    from jaxmoc.pyramid import analyze, synthesize

    lines = ["# The PGA model as a transform for error-bounded coding (`python benchmarks/pga_transform.py`)", "",
             "CODE bytes at the steps of a plain-rounded error-bounded file; PGA + residuals: coordinates "
             "(step in rad) + residual tracks + root, the model's bytes after the plus.", "",
             "| clip | E cm | direct | " + " | ".join(f"k = {k}, step {s:g}" for k in GEODESICS
                                                      for s in COORDINATE_STEPS) + " |",
             "|---|---|---|" + "---|" * (len(GEODESICS) * len(COORDINATE_STEPS))]
    for name, relative in CLIPS:
        motion = jaxmoc.load(DATA / relative)
        rotations = np.asarray(motion.rotations, np.float64)
        for bound in BOUNDS:
            meta = read_sections(encode_bounded(motion, BoundedSettings(bound, rounding_passes=())).data)[1]
            levels, steps = meta["tracks"]["levels"], meta["tracks"]["steps"]
            root = pyramid_codes(motion.root_positions, levels, "euclidean", steps["root"])
            root += pyramid_codes(rotations[:, 0], levels, "quaternion", steps["rotations"][0])
            direct = root + [c for j in range(1, rotations.shape[1])
                             for c in pyramid_codes(rotations[:, j], levels, "quaternion", steps["rotations"][j])]
            cells = []
            for k in GEODESICS:
                model = PoseModel.fit(motion, k=k)
                model_bytes = 2 * (model.mean.shape[0] * 3 + model.geodesics.size)
                t = np.asarray(model.encode(jnp.asarray(rotations[:, 1:], jnp.float32)), np.float64)
                for step in COORDINATE_STEPS:
                    pyramid, (coarse, details) = analyze(t, levels, "euclidean", coarse_step=step, detail_step=step)
                    pose = np.asarray(model.decode(jnp.asarray(np.asarray(synthesize(pyramid)), jnp.float32)),
                                      np.float64)
                    residual = quat.multiply(quat.conjugate(pose), rotations[:, 1:])
                    codes = root + [coarse, *details]
                    codes += [c for j in range(residual.shape[1])
                              for c in pyramid_codes(residual[:, j], levels, "quaternion", steps["rotations"][j + 1])]
                    cells.append(f"{code_bytes(codes)} + {model_bytes}")
            lines.append(f"| {name} | {bound:g} | {code_bytes(direct)} | " + " | ".join(cells) + " |")
            print(lines[-1], flush=True)
    (ROOT / "benchmarks" / "results" / "pga_transform.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
