"""FK against an independent rotation-matrix implementation, on real clips of every skeleton family."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmoc
from jaxmoc import quaternions as quat
from jaxmoc.kinematics import Kinematics


def euler_matrix(order, angles_deg):
    """Rotation matrices of BVH Euler angles, built independently of jaxmoc.quaternions."""
    out = np.broadcast_to(np.eye(3), angles_deg.shape[:-1] + (3, 3)).copy()
    for axis, a in zip(order, np.moveaxis(np.deg2rad(angles_deg), -1, 0)):
        c, s = np.cos(a), np.sin(a)
        m = np.zeros(a.shape + (3, 3))
        i = "XYZ".index(axis)
        j, k = (i + 1) % 3, (i + 2) % 3
        m[..., i, i] = 1
        m[..., j, j] = c
        m[..., k, k] = c
        m[..., j, k] = -s
        m[..., k, j] = s
        out = out @ m
    return out


def reference_positions_from_bvh_channels(skeleton, values):
    """Plain-numpy FK straight from BVH channel values, joint by joint."""
    t = values.shape[0]
    j_count = skeleton.num_joints
    g = np.zeros((t, j_count, 3, 3))
    p = np.zeros((t, j_count, 3))
    col = 0
    for j, chans in enumerate(skeleton.channels):
        block = values[:, col : col + len(chans)]
        col += len(chans)
        offset = np.broadcast_to(skeleton.offsets[j], (t, 3)).copy()
        rot = [(c[0], block[:, n]) for n, c in enumerate(chans) if c.endswith("rotation")]
        for n, c in enumerate(chans):
            if c.endswith("position"):
                offset[:, "XYZ".index(c[0])] = block[:, n]
        r = euler_matrix("".join(a for a, _ in rot), np.stack([v for _, v in rot], -1)) if rot else np.eye(3)
        parent = skeleton.parents[j]
        if parent < 0:
            g[:, j], p[:, j] = r, offset
        else:
            g[:, j] = g[:, parent] @ r
            p[:, j] = p[:, parent] + np.einsum("tij,tj->ti", g[:, parent], offset)
    ends = p[:, skeleton.end_site_parents] + np.einsum("tsij,sj->tsi", g[:, skeleton.end_site_parents], skeleton.end_sites)
    return np.concatenate([p, ends], axis=1)


BVH_FAMILIES = ["bvh/131_02_max.bvh", "bvh/05_20_mb.bvh", "bvh/14_19_daz.bvh",
                "noncmu/bandai_dataset-2_walk_elderly_004.bvh"]


@pytest.mark.parametrize("relative", BVH_FAMILIES)
def test_fk_matches_numpy_reference_on_bvh(relative, load_data):
    from helpers import source_channel_values
    from helpers import data_file

    m = load_data(relative)
    ref = reference_positions_from_bvh_channels(m.skeleton, source_channel_values(data_file(relative)))
    ours = jaxmoc.global_positions(m)
    assert ours.shape == (m.num_frames, m.skeleton.num_points, 3)
    assert np.max(np.abs(ours - ref)) < 1e-4 * m.skeleton.height()


def test_fk_matches_numpy_reference_on_amc(load_data):
    """ASF/AMC: independent FK from bone axes, directions and dofs (C M C^-1 form of the ASF spec)."""
    m = load_data("asfamc/07_05.amc", "asfamc/07.asf")
    s = m.skeleton
    asf = s.asf
    from helpers import data_file

    frames, current = [], None
    for line in data_file("asfamc/07_05.amc").read_text().splitlines():
        tok = line.split()
        if not tok or tok[0].startswith((":", "#")):
            continue
        if len(tok) == 1 and tok[0].isdigit():
            current = {}
            frames.append(current)
        else:
            current[tok[0]] = np.array(tok[1:], float)
    t = len(frames)
    pos = np.zeros((t, s.num_joints, 3))
    world = np.zeros((t, s.num_joints, 3, 3))
    end = {}
    for j, name in enumerate(s.names):
        if j == 0:
            vals = np.stack([f["root"] for f in frames])
            pos[:, 0] = vals[:, :3]
            world[:, 0] = euler_matrix("ZYX", vals[:, [5, 4, 3]])  # rx ry rz applied x first
            end[0] = pos[:, 0]
            continue
        b = asf["bones"][name]
        c = euler_matrix(b["axis_order"][::-1], np.array(b["axis"])[::-1][None])[0]
        if b["dof"]:
            vals = np.stack([f[name] for f in frames])
            angles = np.zeros((t, 3))
            for n, d in enumerate(b["dof"]):
                angles[:, "xyz".index(d[1])] = vals[:, n]
            mot = euler_matrix("ZYX", angles[:, ::-1])
        else:
            mot = np.broadcast_to(np.eye(3), (t, 3, 3))
        parent = s.parents[j]
        parent_c = np.eye(3) if parent == 0 else euler_matrix(
            asf["bones"][s.names[parent]]["axis_order"][::-1], np.array(asf["bones"][s.names[parent]]["axis"])[::-1][None])[0]
        world[:, j] = world[:, parent] @ parent_c.T @ c @ mot
        pos[:, j] = end[parent]
        d = np.array(b["direction"]) / np.linalg.norm(b["direction"]) * b["length"]
        end[j] = pos[:, j] + np.einsum("tij,j->ti", world[:, j] @ c.T, d)
    ours = jaxmoc.global_positions(m)
    assert np.max(np.abs(ours[:, : s.num_joints] - pos)) < 1e-4 * s.height()
    ends = np.stack([end[p] for p in s.end_site_parents], 1)
    assert np.max(np.abs(ours[:, s.num_joints :] - ends)) < 1e-4 * s.height()


@pytest.mark.parametrize("relative", ["bvh/94_01_max.bvh", "bvh/135_03_empi_daz.bvh"])
def test_bone_lengths_constant(relative, load_data):
    m = load_data(relative)
    p = jaxmoc.global_positions(m)
    parents = m.skeleton.point_parents
    bones = np.linalg.norm(p[:, 1:] - p[:, parents[1:]], axis=-1)
    rest = np.linalg.norm(m.skeleton.point_offsets[1:], axis=-1)
    assert np.max(np.abs(bones - rest)) < 1e-4 * m.skeleton.height()


def test_fk_vmap_jit_and_grad(load_data):
    m = load_data("bvh/131_02_max.bvh").slice(0, 64)
    kin = Kinematics.from_skeleton(m.skeleton)
    root = jnp.asarray(m.root_positions, jnp.float32)
    rot = jnp.asarray(m.rotations, jnp.float32)
    batched = jax.jit(lambda r, q: kin.positions(r, q))(root, rot)
    per_frame = jax.vmap(kin.positions)(root, rot)
    np.testing.assert_allclose(np.asarray(batched), np.asarray(per_frame), atol=1e-5)
    depth = [0]
    for p in m.skeleton.parents[1:]:
        depth.append(depth[p] + 1)
    assert len(kin.level_joints) == max(depth) + 1 < m.skeleton.num_joints  # one step per level

    def loss(rotvecs):
        return jnp.sum(kin.positions(root[0], quat.exp(rotvecs)) ** 2)

    v = quat.log(rot[0])
    loss = jax.jit(loss)
    g = jax.jit(jax.grad(loss))(v)
    assert np.all(np.isfinite(np.asarray(g))) and np.any(np.asarray(g) != 0)
    # directional derivative against central differences (float32: loose)
    d = jnp.asarray(np.random.default_rng(0).normal(size=v.shape), jnp.float32) * 1e-2
    fd = (loss(v + d) - loss(v - d)) / 2
    np.testing.assert_allclose(float(jnp.vdot(g, d)), float(fd), rtol=2e-2)
