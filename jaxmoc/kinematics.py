"""Forward kinematics, level by level over the tree depth (pure, jitted, differentiable).

All joints of one depth are computed at once from the level above, so the traced program has one
step per tree level (9 for CMU's 31 joints) instead of one per joint; DESIGN.md §5 measured the
per-joint version compiling for minutes once vmapped and differentiated.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import quaternions as quat
from .skeleton import Motion, Skeleton, tree_depths

__all__ = ["Kinematics", "global_positions", "clip_positions", "motion_global_positions", "reference_positions"]


class Kinematics(eqx.Module):
    """The static structure of a skeleton, ready for batched FK.

    Build with :meth:`from_skeleton`. The depth-sorted permutation is internal; every input and
    output is in the skeleton's own joint order, points being joints then End Sites (``M`` of them).
    """

    offsets: jax.Array  # (J, 3) rest offsets, file units
    end_sites: jax.Array  # (S, 3)
    level_joints: tuple[tuple[int, ...], ...] = eqx.field(static=True)
    # each joint's parent as a position in the level above (depth d's parents all have depth d - 1)
    level_parents: tuple[tuple[int, ...], ...] = eqx.field(static=True)
    inverse_order: tuple[int, ...] = eqx.field(static=True)
    end_site_parents: tuple[int, ...] = eqx.field(static=True)

    @classmethod
    def from_skeleton(cls, skeleton: Skeleton, dtype=jnp.float32) -> "Kinematics":
        """The skeleton's FK structure; ``dtype=np.float64`` keeps NumPy arrays, so that FK runs in
        NumPy at float64 (JAX computes in float32 unless x64 is enabled)."""
        # float32 in NumPy, placed with device_put (the same rounding; an eager JAX conversion, or
        # jnp.asarray of a NumPy array, compiles a program a shape in every new process)
        asarray = np.asarray if np.dtype(dtype) == np.float64 else (lambda x, d: jax.device_put(np.asarray(x, d)))
        return cls.from_tree(skeleton.parents, skeleton.end_site_parents, asarray(skeleton.offsets, dtype),
                             asarray(skeleton.end_sites, dtype))

    @classmethod
    def from_tree(cls, parents, end_site_parents, offsets, end_sites) -> "Kinematics":
        """FK of the tree ``parents`` ``(J,)`` (root -1) with End Sites on ``end_site_parents``
        ``(S,)``, with ``offsets`` ``(J, 3)`` and ``end_sites`` ``(S, 3)`` as given (arrays of
        any kind, traced ones too: the structure is static, the lengths data)."""
        parents = np.asarray(parents)
        depth = tree_depths(parents)
        order = np.argsort(depth, kind="stable")
        position = np.empty_like(order)
        position[order] = np.arange(len(order))
        level_joints, level_parents = [], []
        for d in range(int(depth.max()) + 1):
            joints = order[depth[order] == d]
            above = position[level_joints[-1][0]] if d else 0  # where the level above starts
            level_joints.append(tuple(int(j) for j in joints))
            level_parents.append(tuple(int(position[parents[j]] - above) if d else -1 for j in joints))
        return cls(
            offsets=offsets,
            end_sites=end_sites,
            level_joints=tuple(level_joints),
            level_parents=tuple(level_parents),
            inverse_order=tuple(int(p) for p in position),
            end_site_parents=tuple(int(p) for p in np.asarray(end_site_parents).reshape(-1)),
        )

    @property
    def num_joints(self) -> int:
        return len(self.inverse_order)

    def transforms(self, root_position, rotations, translations=None):
        """Global rotations ``(..., J, 4)`` and positions ``(..., J, 3)`` of every joint.

        Args:
            root_position: ``(..., 3)`` root position, file units.
            rotations: ``(..., J, 4)`` local rotations (unit quaternions, file joint order).
            translations: optional ``(..., J, 3)`` local translations replacing the offsets
                (files that animate positions of inner joints); the root's entry is ignored.
        """
        xp = quat.array_namespace(root_position, rotations, self.offsets)
        local_t = self.offsets if translations is None else translations
        local_t = xp.broadcast_to(local_t, rotations.shape[:-1] + (3,))
        # each level gathers its parents from the level above alone, and the levels are joined once
        # at the end: the same arithmetic as joining level by level, with 30 % less compile time and
        # faster code (a growing concatenation copied every level; its gradient scattered into it)
        g = rotations[..., self.level_joints[0], :]
        p = root_position[..., None, :]
        g_levels, p_levels = [g], [p]
        for joints, parents in zip(self.level_joints[1:], self.level_parents[1:]):
            g_parent = g[..., parents, :]
            p = p[..., parents, :] + quat.rotate(g_parent, local_t[..., joints, :])
            g = quat.multiply(g_parent, rotations[..., joints, :])
            g_levels.append(g)
            p_levels.append(p)
        g_all, p_all = xp.concatenate(g_levels, axis=-2), xp.concatenate(p_levels, axis=-2)
        back = np.asarray(self.inverse_order)
        return g_all[..., back, :], p_all[..., back, :]

    def positions(self, root_position, rotations, translations=None) -> jax.Array:
        """Global positions ``(..., M, 3)`` of all joints then all End Sites (see :meth:`transforms`).

        JAX arrays go through one jitted program (per shape): run eagerly, the levels' operations
        compiled one by one, about 150 small programs and 3-4 s in every new process."""
        if quat.array_namespace(root_position, rotations, self.offsets) is np:
            return self.points(*self.transforms(root_position, rotations, translations))
        return global_positions(self, root_position, rotations, translations)

    def points(self, g, p) -> jax.Array:
        """All ``M`` points ``(..., M, 3)`` from :meth:`transforms`' global rotations and joint positions."""
        if not self.end_site_parents:
            return p
        parents = np.asarray(self.end_site_parents)
        ends = p[..., parents, :] + quat.rotate(g[..., parents, :], self.end_sites)
        return quat.array_namespace(p).concatenate([p, ends], axis=-2)


@eqx.filter_jit
def global_positions(kinematics: Kinematics, root_positions, rotations, translations=None) -> jax.Array:
    """Jitted :meth:`Kinematics.positions` for a whole clip: ``(T, 3), (T, J, 4) -> (T, M, 3)``
    (what that method runs for JAX arrays)."""
    return kinematics.points(*kinematics.transforms(root_positions, rotations, translations))


#: Frames per FK call of :func:`motion_global_positions`: one program per skeleton structure (and
#: dtype), whatever the clip's length. Compiled per length, FK took 1.4 s for each clip of a
#: folder of short clips (2-core CPU); 512 frames of 31 joints take about a millisecond.
FK_CHUNK = 512


def motion_global_positions(motion: Motion, dtype=jnp.float32) -> np.ndarray:
    """``(T, M, 3)`` global positions of every joint and End Site of a motion, file units (NumPy,
    ``dtype``), by the jitted FK in chunks of :data:`FK_CHUNK` frames."""
    kin = Kinematics.from_skeleton(motion.skeleton, dtype)
    return clip_positions(kin, motion.root_positions, motion.rotations, motion.joint_translations, dtype)


def clip_positions(kinematics: Kinematics, root_positions, rotations, translations=None, dtype=jnp.float32) -> np.ndarray:
    """:func:`global_positions` of a whole clip (``(T, 3), (T, J, 4)`` and optional ``(T, J, 3)``
    -> ``(T, M, 3)``, NumPy) in chunks of :data:`FK_CHUNK` frames: one program whatever ``T``."""
    from .cache import in_chunks, module_executable

    arrays = [np.asarray(root_positions, dtype), np.asarray(rotations, dtype),
              None if translations is None else np.asarray(translations, dtype)]
    given = [a for a in arrays if a is not None]
    # stored, so that a new process loads the program (tracing and lowering it took 0.6 s of a
    # short clip's first compress); in_chunks hands it FK_CHUNK rows a call
    fk = module_executable("kinematics.clip_positions", lambda k, *a: (k.positions(*a),), kinematics,
                           tuple(jax.ShapeDtypeStruct((FK_CHUNK,) + a.shape[1:], a.dtype) for a in given))
    return in_chunks(lambda *part: fk(*(x for x in part if x is not None)), arrays, FK_CHUNK)[0]


def reference_positions(motion: Motion) -> np.ndarray:
    """``(T, M, 3)`` float64 global positions of every joint and End Site, computed in NumPy: the
    reference that error bounds are measured on."""
    kin = Kinematics.from_skeleton(motion.skeleton, np.float64)
    tr = None if motion.joint_translations is None else np.asarray(motion.joint_translations, np.float64)
    return kin.positions(np.asarray(motion.root_positions, np.float64), np.asarray(motion.rotations, np.float64), tr)
