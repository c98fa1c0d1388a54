"""Acclaim ASF (skeleton) and AMC (motion) reader and writer.

Each bone ``b`` has a fixed axis frame ``C_b`` (the ASF ``axis`` angles, applied in the listed order)
and a motion rotation ``M_b`` from its ``dof`` angles (applied in the listed order, in ``C_b``'s
frame). With world-space rest directions, the local rotation in jaxmoc's convention
(``G_b = G_parent q_b``, DESIGN.md §2) is ``q_b = C_b M_b C_b^-1``, and a bone's children sit at
``length * direction`` from its start, so a leaf bone gets an End Site there.
"""

from __future__ import annotations

import os

import numpy as np

from .. import quaternions as quat
from ..errors import MotionFormatError
from ..skeleton import Motion, Skeleton
from .bvh import MAX_JOINT_FRAMES, MAX_JOINTS, VALUE_LIMIT, read_text, text_lines, with_unit

__all__ = ["read_asf", "read_amc", "parse_asf", "parse_amc", "write_asf", "write_amc", "format_amc", "format_asf",
           "project_to_dofs", "project_bone", "keeps_bone_rotation"]

_DOF_CHANNEL = {"rx": "Xrotation", "ry": "Yrotation", "rz": "Zrotation",
                "tx": "Xposition", "ty": "Yposition", "tz": "Zposition"}
_ROOT_ORDER = {"RX": "rx", "RY": "ry", "RZ": "rz", "TX": "tx", "TY": "ty", "TZ": "tz"}

#: CMU AMC files carry no frame rate; CMU's listing says 120 fps for most subjects.
DEFAULT_AMC_FRAME_TIME = 1.0 / 120.0


def _acclaim_rotation(angles_rad: np.ndarray, axes: str) -> np.ndarray:
    """Quaternion of Acclaim angles: the first listed axis is applied first (``R = ... R_2 R_1``)."""
    angles_rad = np.asarray(angles_rad, np.float64)
    q = np.tile([1.0, 0.0, 0.0, 0.0], angles_rad.shape[:-1] + (1,))
    for i, a in enumerate(axes.upper()):
        q = quat.multiply(quat.axis_rotation("XYZ".index(a), angles_rad[..., i]), q)
    return q


def _tokens(text: str, path):
    """(line number, tokens) of non-empty, non-comment lines (a leading byte order mark dropped)."""
    for number, line in enumerate(text_lines(text, path), start=1):
        if "#" in line:
            line = line[: line.index("#")]
        tokens = line.split()
        if tokens:
            yield number, tokens


def _numbers(tokens, path, line, what, count=None):
    try:
        stripped = [t.strip("()") for t in tokens]
        if any("_" in t or not t.isascii() for t in stripped):  # float() takes '1_0' and non-ASCII digits
            raise ValueError
        values = [float(t) for t in stripped]
    except ValueError:
        raise MotionFormatError(path, line, f"{what}: expected numbers, found {' '.join(tokens)!r}") from None
    if count is not None and len(values) != count:
        raise MotionFormatError(path, line, f"{what}: expected {count} numbers, found {len(values)}")
    bad = [t for t, v in zip(tokens, values) if not np.isfinite(v)]
    if bad:
        raise MotionFormatError(path, line, f"{what}: {bad[0]!r} is not a finite number")
    big = [v for v in values if abs(v) > VALUE_LIMIT]
    if big:
        raise MotionFormatError(path, line, f"{what}: {big[0]:g} is out of range (more than {VALUE_LIMIT:g} in magnitude)")
    return values


def _refuse_repeats(channels, path, line, what: str) -> None:
    """A channel listed twice (``dof rx rx``, ``order TX TX TZ``) would hide another: an error."""
    seen = set()
    for c in channels:
        if c in seen:
            raise MotionFormatError(path, line, f"{what} lists {c!r} twice")
        seen.add(c)


def _axis_order(token: str, path, line) -> str:
    order = token.upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise MotionFormatError(path, line, f"axis order {token!r} is not a permutation of XYZ")
    return order


def parse_asf(text: str, path=None, cm_per_unit: float | None = None) -> Skeleton:
    """Parse ASF text into a :class:`Skeleton` (``source_format="asf"``)."""
    lines = list(_tokens(text, path))
    if not lines:
        raise MotionFormatError(path, None, "empty file: expected an ASF skeleton")
    degrees = True
    length_scale = 1.0
    root = {"order": ["tx", "ty", "tz", "rx", "ry", "rz"], "axis": "XYZ", "position": [0.0] * 3,
            "orientation": [0.0] * 3}
    bones: dict[str, dict] = {}
    bone_order: list[str] = []
    name_lines: dict[str, int] = {}
    hierarchy: dict[str, list[str]] = {}
    parent_of: dict[str, tuple[str, int]] = {}  # child: (parent, line of the :hierarchy entry)
    parent_lines: dict[str, int] = {}  # first :hierarchy line listing each parent
    section = None
    bone = None
    i = 0
    while i < len(lines):
        number, tokens = lines[i]
        key = tokens[0]
        if key.startswith(":"):
            section = key.lower()
            if section not in (":version", ":name", ":units", ":documentation", ":root", ":bonedata", ":hierarchy", ":skin"):
                raise MotionFormatError(path, number, f"unknown ASF section {key!r}")
            i += 1
            continue
        if section == ":units":
            if key == "angle":
                if len(tokens) < 2 or tokens[1].lower() not in ("deg", "rad"):
                    raise MotionFormatError(path, number, "':units angle' must be 'deg' or 'rad'")
                degrees = tokens[1].lower() == "deg"
            elif key == "length":
                length_scale = _numbers(tokens[1:2], path, number, "length", 1)[0]
        elif section == ":root":
            if key == "order":
                try:
                    root["order"] = [_ROOT_ORDER[t.upper()] for t in tokens[1:]]
                except KeyError as e:
                    raise MotionFormatError(path, number, f"unknown root channel {e.args[0]!r}") from None
                _refuse_repeats(root["order"], path, number, "root order")
            elif key == "axis":
                if len(tokens) != 2:
                    raise MotionFormatError(path, number, "root axis needs an order such as XYZ")
                root["axis"] = _axis_order(tokens[1], path, number)
            elif key in ("position", "orientation"):
                root[key] = _numbers(tokens[1:], path, number, key, 3)
        elif section == ":bonedata":
            if key == "begin":
                bone = {"line": number, "dof": [], "limits": [], "axis": [0.0, 0.0, 0.0], "axis_order": "XYZ"}
            elif key == "end":
                if bone is None or "name" not in bone:
                    raise MotionFormatError(path, number, "bone block without a name")
                for field in ("direction", "length"):
                    if field not in bone:
                        raise MotionFormatError(path, bone["line"], f"bone {bone['name']!r} has no {field}")
                if len(bones) >= MAX_JOINTS:
                    raise MotionFormatError(path, number, f"more than {MAX_JOINTS} bones")
                bones[bone["name"]] = bone
                bone_order.append(bone["name"])
                bone = None
            elif bone is None:
                raise MotionFormatError(path, number, f"{key!r} outside a bone's begin/end")
            elif key == "name":
                if len(tokens) != 2:
                    raise MotionFormatError(path, number, "a bone name is one word")
                name = tokens[1]
                if name == "root":
                    raise MotionFormatError(path, number, "a bone cannot be named 'root' (the name of the ASF root)")
                if name in name_lines:
                    raise MotionFormatError(path, number, f"duplicate bone name {name!r} (first at line {name_lines[name]})")
                name_lines[name] = number
                bone["name"] = name
            elif key == "direction":
                bone["direction"] = _numbers(tokens[1:], path, number, "direction", 3)
            elif key == "length":
                bone["length"] = _numbers(tokens[1:2], path, number, "length", 1)[0]
                if bone["length"] < 0:  # 0 is an Acclaim dummy bone (direction 0 0 0): allowed
                    raise MotionFormatError(path, number, f"bone length must be 0 or more, got {bone['length']:g}")
            elif key == "axis":
                if len(tokens) != 5:
                    raise MotionFormatError(path, number, "axis needs 3 angles and an order such as XYZ")
                bone["axis"] = _numbers(tokens[1:4], path, number, "axis", 3)
                bone["axis_order"] = _axis_order(tokens[4], path, number)
            elif key == "dof":
                dofs = [t.lower() for t in tokens[1:]]
                for d in dofs:
                    if d not in ("rx", "ry", "rz"):
                        raise MotionFormatError(path, number, f"dof {d!r} is not supported (only rx, ry, rz on bones)")
                _refuse_repeats(dofs, path, number, "dof")
                bone["dof"] = dofs
            elif key == "limits":
                # limits may span several lines, one (min max) pair per dof
                pairs = []
                rest = tokens[1:]
                while True:
                    pairs.append(rest)
                    if len(pairs) >= max(len(bone["dof"]), 1) or i + 1 >= len(lines):
                        break
                    if not lines[i + 1][1][0].startswith("("):
                        break
                    i += 1
                    rest = lines[i][1]
                bone["limits"] = [" ".join(p) for p in pairs]
        elif section == ":hierarchy":
            if key not in ("begin", "end"):
                parent = key
                if parent != "root" and parent not in bones:
                    raise MotionFormatError(path, number, f"hierarchy names {parent!r}, which is not a bone")
                parent_lines.setdefault(parent, number)
                for child in tokens[1:]:
                    if child == "root":
                        raise MotionFormatError(path, number, "the root cannot be the child of a bone")
                    if child not in bones:
                        raise MotionFormatError(path, number, f"hierarchy names {child!r}, which is not a bone")
                    if child == parent:
                        raise MotionFormatError(path, number, f"bone {child!r} is listed as its own child (a cycle)")
                    if child in parent_of:
                        first, line = parent_of[child]
                        raise MotionFormatError(
                            path, number, f"bone {child!r} already has the parent {first!r} (line {line}); a bone has one parent"
                        )
                    parent_of[child] = (parent, number)
                    hierarchy.setdefault(parent, []).append(child)
        i += 1
    if bone is not None:
        raise MotionFormatError(path, lines[-1][0], "file ends inside a bone block (truncated?)")
    if not bones:
        raise MotionFormatError(path, None, "no :bonedata: not an ASF skeleton")
    if "root" not in hierarchy:
        raise MotionFormatError(path, None, "no :hierarchy entry for 'root'")

    to_rad = np.deg2rad if degrees else (lambda x: np.asarray(x, np.float64))
    names = ["root"]
    parents = [-1]
    order = []  # depth-first, parents first, children in the order listed
    # An explicit stack: a deep chain must not hit Python's recursion limit. Every bone has at most
    # one parent and the root none, so the walk from the root meets each bone once.
    stack = [(child, 0) for child in reversed(hierarchy.get("root", []))]
    while stack:
        name, parent_index = stack.pop()
        names.append(name)
        parents.append(parent_index)
        order.append(name)
        here = len(names) - 1
        stack.extend((child, here) for child in reversed(hierarchy.get(name, [])))
    if len(names) <= len(bone_order):
        placed = set(names)
        _unplaced_error([b for b in bone_order if b not in placed][0], parent_of, parent_lines, bones, path)
    index = {n: i for i, n in enumerate(names)}
    offsets = np.zeros((len(names), 3))
    offsets[0] = root["position"]
    bone_vectors = {}
    for b in order:
        d = np.asarray(bones[b]["direction"], np.float64)
        norm = np.linalg.norm(d)
        if norm == 0 and bones[b]["length"] != 0:
            raise MotionFormatError(path, bones[b]["line"], f"bone {b!r} has a zero direction")
        bone_vectors[b] = (d / (norm if norm else 1.0)) * bones[b]["length"]
    for i, name in enumerate(names[1:], start=1):
        parent = names[parents[i]]
        offsets[i] = 0.0 if parent == "root" else bone_vectors[parent]
    has_children = {names[p] for p in parents[1:]}
    end_parents = [index[b] for b in order if b not in has_children]
    end_sites = np.array([bone_vectors[names[j]] for j in end_parents]).reshape(-1, 3)

    root_channels = tuple(_DOF_CHANNEL[d] for d in root["order"])
    channels = [root_channels] + [tuple(_DOF_CHANNEL[d] for d in bones[n]["dof"]) for n in names[1:]]
    axis_quats = np.zeros((len(names), 4))
    axis_quats[0] = _acclaim_rotation(to_rad(root["orientation"]), root["axis"])
    for i, n in enumerate(names[1:], start=1):
        axis_quats[i] = _acclaim_rotation(to_rad(bones[n]["axis"]), bones[n]["axis_order"])
    asf = {
        "degrees": degrees,
        "length_scale": length_scale,
        "root": root,
        "bones": {n: {k: v for k, v in bones[n].items() if k != "line"} for n in bone_order},
        "bone_order": bone_order,
        "hierarchy": hierarchy,
        "axis_quaternions": axis_quats,
        "dofs": [list(root["order"])] + [list(bones[n]["dof"]) for n in names[1:]],
    }
    skeleton = Skeleton(tuple(names), np.array(parents), offsets, tuple(channels), end_sites,
                        np.array(end_parents, np.int64), 1.0, "asf", asf)
    return with_unit(skeleton, cm_per_unit, path)


def _unplaced_error(bone: str, parent_of, parent_lines, bones, path):
    """Why a bone is not reached from the root: a cycle, or a branch hanging from no parent."""
    seen, seen_set = [bone], {bone}
    while seen[-1] in parent_of:
        up = parent_of[seen[-1]][0]
        if up in seen_set:  # a cycle: name it, at the line of its last-listed link
            cycle = seen[seen.index(up):]
            line = max(parent_of[b][1] for b in cycle)
            names = " -> ".join(reversed(cycle + [cycle[0]]))
            raise MotionFormatError(path, line, f"the :hierarchy has a cycle: {names}")
        seen.append(up)
        seen_set.add(up)
    top = seen[-1]
    if top in parent_lines:
        raise MotionFormatError(path, parent_lines[top], f"bone {top!r} has children but no parent: it does not hang from root")
    raise MotionFormatError(path, bones[top]["line"], f"bone {top!r} is not in the :hierarchy")


def read_asf(path, cm_per_unit: float | None = None, strict: bool = False) -> Skeleton:
    """Read an ASF skeleton file."""
    return parse_asf(read_text(path, strict), path, cm_per_unit)


def parse_amc(text: str, skeleton: Skeleton, path=None, frame_time: float = DEFAULT_AMC_FRAME_TIME) -> Motion:
    """Parse AMC text for an ASF ``skeleton``. AMC stores no frame rate: ``frame_time`` gives it."""
    if skeleton.asf is None:
        raise MotionFormatError(path, None, "an AMC file needs the ASF skeleton it was recorded with")
    asf = skeleton.asf
    index = {n: i for i, n in enumerate(skeleton.names)}
    dofs = asf["dofs"]
    frames: list[dict[int, list[float]]] = []
    bone_lines: dict[int, int] = {}  # bone: its line in the current frame
    frame_number = frame_line = None  # the current frame's number as the file gives it, and its line
    max_frames = max(1, MAX_JOINT_FRAMES // skeleton.num_joints)
    degrees = asf["degrees"]
    for number, tokens in _tokens(text, path):
        key = tokens[0]
        if key.startswith(":"):
            if key.upper() == ":RADIANS":
                degrees = False
            elif key.upper() == ":DEGREES":
                degrees = True
            continue
        if len(tokens) == 1 and key.isascii() and key.isdigit():
            n = int(key)
            if frames:
                if len(frames[-1]) != len(index):
                    missing = [b for b, i in index.items() if i not in frames[-1] and dofs[i]]
                    if missing:
                        raise MotionFormatError(path, number, f"frame {frame_number} lacks bone {missing[0]!r}")
                if n != frame_number + 1:
                    what = "repeats" if n == frame_number else "skips" if n > frame_number else "goes back"
                    raise MotionFormatError(
                        path, number, f"frame number {n} after frame {frame_number} {what}: frames must be numbered consecutively"
                    )
            if len(frames) >= max_frames:
                raise MotionFormatError(path, number, f"more than {max_frames} frames of {skeleton.num_joints} bones "
                                        f"({MAX_JOINT_FRAMES} joint-frames is the most a motion may hold)")
            frame_number, frame_line = n, number
            frames.append({})
            bone_lines = {}
            continue
        if not frames:
            raise MotionFormatError(path, number, f"{key!r} before the first frame number")
        if key not in index:
            raise MotionFormatError(path, number, f"bone {key!r} is not in the ASF skeleton")
        j = index[key]
        if j in bone_lines:
            raise MotionFormatError(
                path, number, f"bone {key!r} is listed twice in frame {frame_number} (first at line {bone_lines[j]})"
            )
        bone_lines[j] = number
        values = _numbers(tokens[1:], path, number, f"bone {key!r}")
        if len(values) != len(dofs[j]):
            raise MotionFormatError(
                path, number, f"bone {key!r} has {len(values)} values; the ASF gives it {len(dofs[j])} dofs"
            )
        frames[-1][j] = values
    if not frames:
        raise MotionFormatError(path, None, "no frames: expected frame numbers followed by bone lines")
    last = frames[-1]
    missing = [n for n, i in index.items() if i not in last and dofs[i]]
    if missing:
        raise MotionFormatError(path, frame_line, f"last frame ({frame_number}) lacks bone {missing[0]!r}: truncated file?")

    t = len(frames)
    j_count = skeleton.num_joints
    root_positions = np.tile(skeleton.offsets[0], (t, 1))
    rotations = np.tile([1.0, 0.0, 0.0, 0.0], (t, j_count, 1))
    axis_q = asf["axis_quaternions"]
    scale = np.pi / 180.0 if degrees else 1.0
    for j in range(j_count):
        if not dofs[j]:
            continue
        values = np.array([f.get(j, [0.0] * len(dofs[j])) for f in frames], np.float64)
        rot_cols = [c for c, d in enumerate(dofs[j]) if d[0] == "r"]
        for c, d in enumerate(dofs[j]):
            if d[0] == "t":
                root_positions[:, "xyz".index(d[1])] = values[:, c]
        if rot_cols:
            axes = "".join(dofs[j][c][1] for c in rot_cols)
            m = _acclaim_rotation(values[:, rot_cols] * scale, axes)
            c = np.broadcast_to(axis_q[j], m.shape)
            rotations[:, j] = quat.multiply(quat.multiply(c, m), quat.conjugate(c))
    return Motion(skeleton, frame_time, root_positions, quat.make_continuous(rotations, axis=0))


def read_amc(path, skeleton: Skeleton, frame_time: float = DEFAULT_AMC_FRAME_TIME, strict: bool = False) -> Motion:
    """Read an AMC motion for an ASF ``skeleton`` (see :func:`read_asf`)."""
    return parse_amc(read_text(path, strict), skeleton, path, frame_time)


def _acclaim_angles(q: np.ndarray, axes: str) -> np.ndarray:
    """Inverse of :func:`_acclaim_rotation` (``(T, 4)`` to ``(T, len(axes))`` radians)."""
    # Acclaim applies the first listed axis first: the BVH order reversed.
    return quat.euler_track(q, axes.upper()[::-1])[:, ::-1]


def format_amc(motion: Motion) -> str:
    """AMC text of a motion on an ASF skeleton (angles in the ASF's unit)."""
    skel = motion.skeleton
    if skel.asf is None:
        raise ValueError("format_amc needs a motion on an ASF skeleton; write BVH instead")
    asf = skel.asf
    axis_q = asf["axis_quaternions"]
    to_unit = np.rad2deg if asf["degrees"] else (lambda x: x)
    columns = {}
    for j, d in enumerate(asf["dofs"]):
        if not d:
            continue
        c = np.broadcast_to(axis_q[j], motion.rotations[:, j].shape)
        m = quat.multiply(quat.multiply(quat.conjugate(c), motion.rotations[:, j]), c)
        rot = [x for x in d if x[0] == "r"]
        angles = to_unit(_acclaim_angles(m, "".join(x[1] for x in rot))) if rot else None
        cols = []
        for x in d:
            if x[0] == "t":
                cols.append(motion.root_positions[:, "xyz".index(x[1])])
            else:
                cols.append(angles[:, rot.index(x)])
        columns[j] = np.stack(cols, axis=1)
    out = [":FULLY-SPECIFIED", ":DEGREES" if asf["degrees"] else ":RADIANS"]
    for f in range(motion.num_frames):
        out.append(str(f + 1))
        for j in columns:
            out.append(skel.names[j] + " " + " ".join(f"{v:.6g}" for v in columns[j][f]))
    return "\n".join(out) + "\n"


def write_amc(motion: Motion, path) -> None:
    """Write the AMC file of a motion on an ASF skeleton (not atomic; :func:`jaxmoc.save` is)."""
    with open(path, "w") as f:
        f.write(format_amc(motion))


def format_asf(skeleton: Skeleton) -> str:
    """ASF text of an ASF skeleton, as read (units, root, bones, hierarchy)."""
    asf = skeleton.asf
    if asf is None:
        raise ValueError("format_asf needs an ASF skeleton")
    r = asf["root"]
    out = [":version 1.10", ":name jaxmoc", ":units", f"  length {asf['length_scale']:.6g}",
           f"  angle {'deg' if asf['degrees'] else 'rad'}", ":root",
           "   order " + " ".join(d.upper() for d in r["order"]), f"   axis {r['axis']}",
           "   position " + " ".join(f"{v:.6g}" for v in r["position"]),
           "   orientation " + " ".join(f"{v:.6g}" for v in r["orientation"]), ":bonedata"]
    for i, name in enumerate(asf["bone_order"], start=1):
        b = asf["bones"][name]
        out += ["  begin", f"     id {i}", f"     name {name}",
                "     direction " + " ".join(f"{v:.6g}" for v in b["direction"]), f"     length {b['length']:.6g}",
                "     axis " + " ".join(f"{v:.6g}" for v in b["axis"]) + f" {b['axis_order']}"]
        if b["dof"]:
            out.append("    dof " + " ".join(b["dof"]))
            if b["limits"]:
                out.append("    limits " + "\n           ".join(b["limits"]))
        out.append("  end")
    out += [":hierarchy", "  begin"]
    out += ["    " + p + " " + " ".join(c) for p, c in asf["hierarchy"].items()]
    out.append("  end")
    return "\n".join(out) + "\n"


def write_asf(skeleton: Skeleton, path) -> None:
    with open(path, "w") as f:
        f.write(format_asf(skeleton))


def project_to_dofs(motion: Motion) -> Motion:
    """The motion with every bone's rotation reduced to its ASF dofs (what an AMC file can hold).

    Rotations that come out of a pose model are not confined to a bone's dofs (a knee with only
    ``rx`` gets small turns about other axes); writing AMC drops those turns, so the decoder
    applies the same projection to give back exactly what the file will say.
    """
    skel = motion.skeleton
    if skel.asf is None:
        return motion
    rotations = motion.rotations.copy()
    for j in range(skel.num_joints):
        rotations[:, j] = project_bone(skel, j, rotations[:, j])
    return motion.replace(rotations=quat.make_continuous(rotations, axis=0))


def keeps_bone_rotation(skeleton: Skeleton, j: int) -> bool:
    """Whether bone ``j`` is an inner bone with three rotation dofs, which :func:`project_bone`
    leaves as it is (the root is always reduced: its angles are taken in its own axis frame)."""
    return j != 0 and sum(x[0] == "r" for x in skeleton.asf["dofs"][j]) == 3


def project_bone(skeleton: Skeleton, j: int, q: np.ndarray) -> np.ndarray:
    """One bone's rotation track ``(T, 4)`` reduced to its ASF dofs (unchanged for an inner bone
    with three rotation dofs)."""
    rot = [x[1] for x in skeleton.asf["dofs"][j] if x[0] == "r"]
    if keeps_bone_rotation(skeleton, j):
        return q
    c = np.broadcast_to(skeleton.asf["axis_quaternions"][j], q.shape)
    if rot:
        m = quat.multiply(quat.multiply(quat.conjugate(c), q), c)
        m = _acclaim_rotation(_acclaim_angles(m, "".join(rot)), "".join(rot))
    else:
        m = np.tile([1.0, 0.0, 0.0, 0.0], (q.shape[0], 1))
    return quat.multiply(quat.multiply(c, m), quat.conjugate(c))
