"""Retarget a capture's motion onto the user's own armature (Mixamo, Rigify, UE5 Mannequin, CMU/BVH, …).

The source is one person of a results file: SMPL-topology local rotations and a pelvis path,
posed on the rest skeleton the bake uses (core/armature.py) with the floor at z = 0. The target
is any armature. A **bone map** pairs SMPL joints with target bones (``retarget_maps/*.json``,
or a user JSON file with the same layout; ``auto`` picks the built-in map that finds the most
bones, else maps by names and topology).

How each frame is made (all in the target's armature space, numpy, then keyed in bulk):
1. **Rest alignment.** For every mapped bone a constant rotation ``C`` takes the target bone's
   rest frame (its direction, and the body's front or up) onto the source bone's rest frame. This
   absorbs T- vs A-pose, different bone rolls and a rig facing another way.
2. **Rotations.** A mapped bone's posed rotation is ``R_s(f) · C · Rest``, with ``R_s`` the source
   bone's world rotation relative to its rest: the target bone then points where the source
   bone points and twists with it. Unmapped bones keep their rest pose relative to their parent.
3. **Root motion.** The mapped hips bone follows the source pelvis scaled by the leg-length ratio
   ``s = target (thigh + shin) / source (thigh + shin)``: travel × s, height offset × s.
4. **Planted feet.** Where the source reports a foot contact, an analytic two-bone IK (thigh and
   shin; the knee stays in its bend plane) puts the target's ankle on the source ankle's path
   scaled by ``s`` (``feet="follow"``: a planted foot stays planted, a sliding one slides ``s`` ×
   as far), or holds it at the contact's mean (``"pin"``), blending over ``BLEND_FRAMES``.
   Rigs whose parents are constrained (generated Rigify controls) get their bases through
   Blender's own evaluation (:func:`bases_evaluated`).
5. The result is keyed into a new Action on the target (``<capture> P<id> retarget``), so it
   exports with the presets of core/export/export.py.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

import bpy
import numpy as np

from ...wham_blender.body import fingers as fg
from ...wham_blender.body import skeleton
from ...wham_blender.body.ground import frame_runs
from ...wham_blender.body.kinematics import two_bone_ik
from ...wham_blender.body.rotations import make_continuous
from ...wham_blender.errors import InputError
from ..scene import armature as armature_mod
from ..scene import bake, coords, markers
from ..scene import scene as scene_mod
from ..scene.fingers import FINGER_NAME_MAPS, finger_rest

MAPS_DIR = Path(__file__).resolve().parent / "retarget_maps"
BUILTIN_MAPS = ("mixamo", "rigify", "rigify_generated", "unreal", "cmu")
# The source's joints: SMPL's 24, then the 30 SMPL-H finger joints (at rest on their wrists when
# the capture has no hands). Built-in maps of rigs with fingers get those from core/fingers.py.
SOURCE_JOINTS = tuple(skeleton.JOINT_NAMES) + tuple(fg.HAND_JOINT_NAMES)
_FINGER_MAP = {"mixamo": "mixamo", "rigify": "rigify", "rigify_generated": "rigify", "unreal": "ue5"}
MIN_MAPPED = 10                  # a usable map finds at least this many bones, legs included
REQUIRED = ("pelvis", "left_hip", "left_knee", "left_ankle", "right_hip", "right_knee", "right_ankle")
CONTACT_THRESHOLD = 0.5
BLEND_FRAMES = 3
# Planted feet: "follow" keeps the ankle on the source ankle's path scaled like the root (a planted
# source foot stays planted, a sliding one slides no more than scaled); "pin" holds it at the
# contact's mean position (no slide, at the cost of leg directions when the source slides);
# "free" leaves the legs as the rotations put them.
FEET_MODES = ("follow", "pin", "free")
_FRONT = np.array([0.0, -1.0, 0.0])
_UP = np.array([0.0, 0.0, 1.0])


class RetargetError(InputError):
    """The retarget cannot run: no such armature, map, person, or the map finds too few bones."""


@dataclass
class BoneMap:
    """SMPL joint name → target bone name, with where it came from."""

    name: str
    bones: dict[str, str]
    description: str = ""
    unmatched: list[str] = field(default_factory=list)

    def to_json(self) -> dict:
        return {"name": self.name, "description": self.description, "bones": dict(self.bones)}

    def save(self, path) -> str:
        path = Path(path)
        path.write_text(json.dumps(self.to_json(), indent=2) + "\n")
        return str(path)


@dataclass
class RetargetResult:
    armature_name: str
    action_name: str
    bone_map: BoneMap
    frame_range: tuple[int, int]
    leg_scale: float
    mapped: list[str]
    pinned_frames: int
    person_id: int = 0


# --- maps -----------------------------------------------------------------------------------

def load_map(spec: str) -> BoneMap:
    """A built-in map by name, or a JSON file ``{"name", "bones": {smpl joint: bone}}``."""
    if spec in BUILTIN_MAPS:
        path = MAPS_DIR / f"{spec}.json"
    else:
        path = Path(spec).expanduser()
        if path.suffix.lower() != ".json" or not path.is_file():
            raise RetargetError(f"bone map {spec!r} is neither one of {', '.join(('auto',) + BUILTIN_MAPS)} "
                                f"nor an existing .json file")
    try:
        data = json.loads(path.read_text())
        bones = {str(k): str(v) for k, v in data["bones"].items()}
    except (OSError, ValueError, KeyError, AttributeError, TypeError) as exc:
        raise RetargetError(f"bone map {path} is not a JSON object with a 'bones' table: {exc}") from exc
    unknown = sorted(set(bones) - set(SOURCE_JOINTS))
    if unknown:
        raise RetargetError(f"bone map {path}: {unknown} are not SMPL joints or SMPL-H finger joints "
                            f"({', '.join(SOURCE_JOINTS)})")
    if spec in _FINGER_MAP:  # the rig's finger bones can follow the 30 finger joints (see retarget)
        for joint, bone in FINGER_NAME_MAPS[_FINGER_MAP[spec]].items():
            bones.setdefault(joint, bone)
    return BoneMap(str(data.get("name", path.stem)), bones, str(data.get("description", "")))


def _norm(name: str) -> str:
    """Bone name without namespace/prefix (``mixamorig:``, ``DEF-``) and punctuation, lower case."""
    name = name.split(":")[-1].split("|")[-1]
    name = re.sub(r"^(DEF|ORG|MCH)[-_.]", "", name)
    return re.sub(r"[^a-z0-9]", "", name.lower())


def resolve_map(bone_map: BoneMap, arm) -> BoneMap:
    """The map with names matched to the armature's bones (exact, else prefix/case-insensitive)."""
    names = [b.name for b in arm.data.bones]
    by_norm = {}
    for n in names:
        by_norm.setdefault(_norm(n), n)
    bones, missing = {}, []
    for joint, bone in bone_map.bones.items():
        hit = bone if bone in arm.data.bones else by_norm.get(_norm(bone))
        if hit is None:
            missing.append(joint)
        else:
            bones[joint] = hit
    return BoneMap(bone_map.name, bones, bone_map.description, missing)


def auto_map(arm) -> BoneMap:
    """The built-in map that finds most bones (all leg bones required), else names + topology."""
    best = None
    for name in BUILTIN_MAPS:
        found = resolve_map(load_map(name), arm)
        if all(j in found.bones for j in REQUIRED) and (best is None or len(found.bones) > len(best.bones)):
            best = found
    if best is not None and len(best.bones) >= MIN_MAPPED:
        return best
    by_name = heuristic_map(arm)
    if all(j in by_name.bones for j in REQUIRED) and len(by_name.bones) >= MIN_MAPPED:
        return by_name
    by_shape = topology_map(arm)
    return by_shape if len(by_shape.bones) > len(by_name.bones) else by_name


_KEYWORDS = {   # joint (without side) → name fragments, most specific first
    "hip": ("upleg", "upperleg", "thigh", "femur"),
    "knee": ("lowerleg", "shin", "calf", "knee", "leg"),
    "ankle": ("foot", "ankle"),
    "foot": ("toebase", "toe", "ball"),
    "collar": ("clavicle", "collar", "shoulder"),
    "shoulder": ("upperarm", "uparm", "arm"),
    "elbow": ("forearm", "lowerarm", "elbow"),
    "wrist": ("hand", "wrist"),
}
_EXCLUDE = ("twist", "ik", "pole", "end", "roll", "finger", "thumb", "index", "middle", "ring", "pinky",
            "target", "ctrl", "helper", "corrective")


def _side(name: str, head_x: float) -> str:
    raw = name.split(":")[-1]
    low = raw.lower()
    if re.search(r"(^|[^a-z])l($|[^a-z])|left|\.l$|_l$", low):
        return "left"
    if re.search(r"(^|[^a-z])r($|[^a-z])|right|\.r$|_r$", low):
        return "right"
    if abs(head_x) > 1e-4:
        return "left" if head_x > 0 else "right"
    return ""


def heuristic_map(arm) -> BoneMap:
    """Map by name fragments, sides from names or the bone's side of the body, spine by depth."""
    bones = arm.data.bones
    taken, result = set(), {}
    depth = {b.name: len(b.parent_recursive) for b in bones}
    candidates = [b for b in bones if not any(x in _norm(b.name) for x in _EXCLUDE)]
    for base in ("hips", "pelvis", "hip", "root"):
        hit = [b for b in candidates if _norm(b.name) == base and b.children]
        if hit:
            result["pelvis"] = hit[0].name
            taken.add(hit[0].name)
            break
    for joint, words in _KEYWORDS.items():
        for side in ("left", "right"):
            for word in words:
                hits = [b for b in candidates if b.name not in taken and word in _norm(b.name).replace("left", "")
                        .replace("right", "") and _side(b.name, b.head_local.x) == side]
                if joint == "knee":
                    hits = [b for b in hits if not any(w in _norm(b.name) for w in ("up", "thigh"))]
                if joint == "shoulder":
                    hits = [b for b in hits if not any(w in _norm(b.name) for w in ("fore", "lower"))]
                if hits:
                    pick = min(hits, key=lambda b: depth[b.name])
                    result[f"{side}_{joint}"] = pick.name
                    taken.add(pick.name)
                    break
    spine = sorted([b for b in candidates if b.name not in taken and any(
        w in _norm(b.name) for w in ("spine", "chest", "back", "torso", "abdomen"))], key=lambda b: depth[b.name])
    for joint, k in zip(("spine1", "spine2", "spine3"), (0, len(spine) // 2, len(spine) - 1)):
        if spine and spine[k].name not in result.values():
            result[joint] = spine[k].name
    for joint in ("neck", "head"):
        hits = [b for b in candidates if b.name not in taken and _norm(b.name).startswith(joint)]
        if hits:
            result[joint] = min(hits, key=lambda b: depth[b.name]).name
            taken.add(result[joint])
    return BoneMap("auto", result, "matched by bone names and body side", [j for j in skeleton.JOINT_NAMES
                                                                              if j not in result])


def _follow(bone, count: int, going) -> list:
    """``bone`` and up to ``count - 1`` descendants, each time the child that best follows ``going``."""
    out = [bone]
    while len(out) < count and out[-1].children:
        out.append(max(out[-1].children, key=lambda c: going(c) + 1e-3 * len(c.children_recursive)))
    return out


def topology_map(arm) -> BoneMap:
    """Map by the skeleton's shape alone (for rigs named ``Bone.001`` …): in the rest pose.

    The hips are the highest-up bone with a branch going up and two going down; each leg is
    the downward branch (an extra hip-joint bone is skipped when its child goes down further),
    followed to the toe; the spine goes up to the first bone with three branches (the chest),
    whose sideways branches are the arms (collar, upper arm, forearm, hand) and whose upward one
    is the neck and head. Sides come from the bone's side of the body (+X = left).
    """
    def head(b):
        return np.array(b.head_local)

    def down(b):
        return -(np.array(b.tail_local) - head(b))[2]

    def spread(b):
        return len(b.children_recursive)

    def side(b):
        return "left" if np.array(b.tail_local)[0] > head(b)[0] else "right"

    def branch_end(b):
        return np.array(max([b] + list(b.children_recursive), key=lambda x: -np.array(x.tail_local)[2]).tail_local)

    result = {}
    for hips in sorted(arm.data.bones, key=lambda b: len(b.parent_recursive)):
        kids = list(hips.children)
        legs = [k for k in kids if branch_end(k)[2] < head(hips)[2] - 0.3 * max(head(hips)[2], 1e-6)]
        ups = [k for k in kids if k not in legs and spread(k) >= 3]
        if len(legs) >= 2 and ups:
            break
    else:
        return BoneMap("topology", {}, "no hips with a spine and two legs found")
    result["pelvis"] = hips.name
    for leg in sorted(legs, key=lambda k: branch_end(k)[2])[:2]:
        chain = _follow(leg, 5, down)
        if len(chain) > 4 or (len(chain) > 1 and down(chain[0]) < 0.5 * down(chain[1])):
            chain = chain[1:]                                   # a hip-joint bone (CMU's LHipJoint)
        s = "left" if np.mean([np.array(b.tail_local)[0] for b in chain]) > head(hips)[0] else "right"
        for joint, bone in zip(("hip", "knee", "ankle", "foot"), chain):
            result[f"{s}_{joint}"] = bone.name
    spine = [max(ups, key=spread)]
    while spine[-1].children and len(spine[-1].children) < 3 and len(spine) < 6:
        spine.append(max(spine[-1].children, key=spread))
    chest = spine[-1]
    body = spine[:-1] if len(spine) > 1 else spine
    for joint, k in zip(("spine1", "spine2", "spine3"), (0, len(body) // 2, len(spine) - 1)):
        result.setdefault(joint, spine[min(k, len(spine) - 1)].name)
    branches = list(chest.children)
    if len(branches) >= 3:
        neck = max(branches, key=lambda b: -down(b))
        chain = [neck]             # up the neck through single children that go on (not end bones)
        while len(chain[-1].children) == 1 and chain[-1].children[0].children and len(chain) < 6:
            chain.append(chain[-1].children[0])
        top = max(chain[1:] or chain, key=lambda b: np.array(b.tail_local)[2])   # the crown is highest
        result["neck"], result["head"] = neck.name, top.name
        for arm_root in [b for b in branches if b is not neck]:
            chain = _follow(arm_root, 4, lambda b: abs(np.array(b.tail_local)[0] - np.array(b.head_local)[0]))
            s = side(chain[-1])
            for joint, bone in zip(("collar", "shoulder", "elbow", "wrist"), chain):
                result.setdefault(f"{s}_{joint}", bone.name)
    return BoneMap("topology", result, "matched by the skeleton's shape in the rest pose",
                   [j for j in skeleton.JOINT_NAMES if j not in result])


def choose_map(arm, spec: str = "auto") -> BoneMap:
    bone_map = auto_map(arm) if spec == "auto" else resolve_map(load_map(spec), arm)
    missing = [j for j in REQUIRED if j not in bone_map.bones]
    if missing or len(bone_map.bones) < MIN_MAPPED:
        raise RetargetError(f"bone map {bone_map.name!r} finds only {len(bone_map.bones)} bone(s) of armature "
                            f"{arm.name!r} (missing {', '.join(missing) or 'too many'}): pass --map with a JSON map")
    return bone_map


# --- the source -----------------------------------------------------------------------------

@dataclass
class Source:
    """One person's motion in Blender axes, floor at z = 0."""

    rotations: np.ndarray      # (F, 54, 3, 3) world rotation of each joint (SOURCE_JOINTS) relative to the rest
    joints: np.ndarray         # (F, 24, 3) joint positions
    rest_heads: np.ndarray     # (24, 3) rest joints (T-pose, floor at 0, facing −Y)
    rest_dirs: np.ndarray      # (54, 3) unit rest bone directions (joint → child; fingers: to the next knuckle)
    contact: np.ndarray        # (F, 4) contact probabilities (CONTACT_NAMES)
    frame_ids: np.ndarray      # (F,) video frames
    leg_length: float
    fps: float


def source_motion(results, person_id: int | None) -> tuple[int, Source]:
    ids = sorted(results.persons)
    if not ids:
        raise RetargetError("the results file holds no person")
    if person_id is None:
        person_id = max(ids, key=lambda i: results.persons[i].n_frames)
    if person_id not in results.persons:
        raise RetargetError(f"person id {person_id} not in the results (it has {ids})")
    person = results.persons[person_id]
    if person.n_frames < 1:
        raise RetargetError(f"person {person_id} has no tracked frames")
    rest = armature_mod.rest_skeleton(person)
    sites, joints = markers.foot_sites(person.pose_world, person.trans_world, rest.canonical, rest.site_offsets)
    ground = markers.ground_height([sites], [person.contact])
    joints_bl = markers.sites_to_blender(joints, ground)
    rot, _ = skeleton.forward_kinematics(person.pose_world, rest.canonical, person.trans_world)
    rot = np.concatenate([rot, _finger_rotations(rot, person.pose_hands)], axis=1)   # (F, 54, 3, 3)
    f_heads, f_tails, _ = finger_rest(rest.heads)
    dirs = np.concatenate([rest.tails - rest.heads, f_tails - f_heads])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    leg = float(np.linalg.norm(rest.heads[1] - rest.heads[4]) + np.linalg.norm(rest.heads[4] - rest.heads[7]))
    return person_id, Source(coords.rotations_to_blender(rot), joints_bl, rest.heads, dirs,
                             np.asarray(person.contact, dtype=np.float64), np.asarray(person.frame_ids),
                             leg, float(results.fps))


def with_fingers(bones: dict, hands: bool) -> dict:
    """The map's bones for a capture with (``hands``) or without finger motion: with it, the finger
    joints drive the rig's finger bones, and a body joint that stood in for one (SMPL's hand end →
    the middle finger's first bone) gives it up; without it, the rig's fingers stay at rest."""
    fingers = {j: b for j, b in bones.items() if j in fg.HAND_JOINT_NAMES}
    body = {j: b for j, b in bones.items() if j not in fg.HAND_JOINT_NAMES}
    if not hands:
        return body
    claimed = set(fingers.values())
    return {**{j: b for j, b in body.items() if b not in claimed}, **fingers}


def _finger_rotations(body_rot: np.ndarray, pose_hands) -> np.ndarray:
    """World rotations (F, 30, 3, 3) of the finger joints relative to their rest: each wrist's, times
    the chain of ``pose_hands`` locals (``body/fingers.hand_fk``'s composition); at rest on the
    wrist when the capture has no hands."""
    n = body_rot.shape[0]
    local = np.broadcast_to(np.eye(3), (n, 30, 3, 3)) if pose_hands is None else np.asarray(pose_hands, np.float64)
    out = np.empty((n, 30, 3, 3))
    parents = fg.hand_parents()
    for j in range(30):
        side = fg.SIDES[j // 15]
        parent = body_rot[:, fg.WRIST_OF_SIDE[side]] if parents[j] < 0 else out[:, parents[j]]
        out[:, j] = parent @ local[:, j]
    return out


# --- the solve (numpy) ----------------------------------------------------------------------

def _frame(direction: np.ndarray, front: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Orthonormal frame (3, 3), columns (side, direction, third), from a bone direction."""
    d = direction / np.linalg.norm(direction)
    ref = up if abs(d @ front) > 0.7 else front
    side = np.cross(d, ref)
    side /= np.linalg.norm(side)
    return np.stack([side, d, np.cross(side, d)], axis=1)


@dataclass
class _Rig:
    names: list[str]
    parents: list[int]
    rest: np.ndarray           # (B, 4, 4) armature-space rest matrices


def _rig(arm) -> _Rig:
    bones = sorted(arm.data.bones, key=lambda b: len(b.parent_recursive))
    names = [b.name for b in bones]
    index = {n: i for i, n in enumerate(names)}
    parents = [index[b.parent.name] if b.parent is not None else -1 for b in bones]
    rest = np.array([np.array(b.matrix_local) for b in bones])
    return _Rig(names, parents, rest)


def _fk_heads(rig: _Rig, rot: np.ndarray, top_heads: dict[int, np.ndarray]) -> np.ndarray:
    """Posed heads (F, B, 3) from posed armature-space rotations (F, B, 3, 3)."""
    n = rot.shape[0]
    heads = np.empty((n, len(rig.names), 3))
    for b, p in enumerate(rig.parents):
        if p < 0:
            heads[:, b] = top_heads.get(b, np.broadcast_to(rig.rest[b, :3, 3], (n, 3)))
        else:
            offset = rig.rest[p, :3, :3].T @ (rig.rest[b, :3, 3] - rig.rest[p, :3, 3])
            heads[:, b] = heads[:, p] + rot[:, p] @ offset
    return heads


def solve(arm, source: Source, bone_map: BoneMap, feet: str = "follow") -> tuple[_Rig, np.ndarray, np.ndarray, float, int]:
    """Posed armature-space rotations (F, B, 3, 3) and heads (F, B, 3) of the target's bones."""
    rig = _rig(arm)
    index = {n: i for i, n in enumerate(rig.names)}
    obj_rot = np.array(arm.matrix_world.to_3x3().normalized())         # armature → world rotation
    obj_scale = float(np.cbrt(abs(np.linalg.det(np.array(arm.matrix_world.to_3x3())))))
    world = np.array(arm.matrix_world)
    # Source quantities in armature space.
    rs = np.einsum("ij,fkjl,lm->fkim", obj_rot.T, source.rotations, obj_rot)
    s_dirs = source.rest_dirs @ obj_rot                                  # (24, 3) = Rᵀ d
    front, up = obj_rot.T @ _FRONT, obj_rot.T @ _UP
    mapped = {index[b]: SOURCE_JOINTS.index(j) for j, b in bone_map.bones.items()}
    # Target facing from its hips (left − right thigh heads), in armature space.
    lt, rt = index[bone_map.bones["left_hip"]], index[bone_map.bones["right_hip"]]
    left = rig.rest[lt, :3, 3] - rig.rest[rt, :3, 3]
    t_front = np.cross(left, up)
    t_front = t_front / max(np.linalg.norm(t_front), 1e-9) if np.linalg.norm(t_front) > 1e-9 else front
    n = source.rotations.shape[0]
    rot = np.empty((n, len(rig.names), 3, 3))
    for b, p in enumerate(rig.parents):
        rest_rot = rig.rest[b, :3, :3]
        if b in mapped:
            j = mapped[b]
            align = _frame(s_dirs[j], front, up) @ _frame(rest_rot[:, 1], t_front, up).T
            rot[:, b] = rs[:, j] @ (align @ rest_rot)[None]
        elif p < 0:
            rot[:, b] = rest_rot
        else:
            rot[:, b] = rot[:, p] @ (rig.rest[p, :3, :3].T @ rest_rot)[None]
    # Root motion: the mapped hips follow the source pelvis, scaled by the leg-length ratio.
    leg_t = _leg_length(rig, index, bone_map) * obj_scale
    scale = leg_t / source.leg_length
    hips = index[bone_map.bones["pelvis"]]
    hips_rest_world = world[:3, :3] @ rig.rest[hips, :3, 3] + world[:3, 3]
    pelvis = source.joints[:, 0]
    target_world = np.empty_like(pelvis)
    target_world[:, :2] = scale * pelvis[:, :2]
    target_world[:, 2] = hips_rest_world[2] + scale * (pelvis[:, 2] - source.rest_heads[0, 2])
    hips_arm = (target_world - world[:3, 3]) @ np.linalg.inv(world[:3, :3]).T
    heads = _heads_with_hips(rig, rot, hips, hips_arm)
    pinned = 0
    if feet not in FEET_MODES:
        raise RetargetError(f"feet must be one of {', '.join(FEET_MODES)}, got {feet!r}")
    if feet != "free":
        inv = np.linalg.inv(world[:3, :3])
        for side, contacts, joint in (("left", (0, 1), 7), ("right", (2, 3), 8)):
            ids = [index.get(bone_map.bones.get(f"{side}_{j}", ""), -1) for j in ("hip", "knee", "ankle")]
            if min(ids) < 0:
                continue
            planted = (source.contact[:, list(contacts)] > CONTACT_THRESHOLD).any(axis=1)
            # The source's hip → ankle vector, scaled like the root, from the target's own hip:
            # a planted source foot stays planted (up to the hips' rest offsets turning with the
            # pelvis), a sliding one slides no more than scaled, and the leg keeps its direction.
            src_hip = source.joints[:, joint - 6]                   # SMPL hips 1/2 for ankles 7/8
            hip_world = heads[:, ids[0]] @ world[:3, :3].T + world[:3, 3]
            relative = hip_world + scale * (source.joints[:, joint] - src_hip)
            # Within each contact, the scaled world path plus that interval's mean offset to the
            # hip-relative goal: the foot slides exactly as much as the scaled source's.
            world_path = scale * source.joints[:, joint]
            goal = relative.copy()
            for start, stop in frame_runs(planted, source.frame_ids):
                goal[start:stop] = world_path[start:stop] + (relative[start:stop] - world_path[start:stop]).mean(axis=0)
            weight = _contact_weights(planted, source.frame_ids, goal, feet == "pin")
            goal_arm = (goal - world[:3, 3]) @ inv.T
            pinned += _pin_foot(rig, rot, heads, ids, weight, goal_arm)
            heads = _heads_with_hips(rig, rot, hips, hips_arm)
    return rig, rot, heads, scale, pinned


def _heads_with_hips(rig, rot, hips, hips_arm):
    """FK heads with the hips bone's head placed at ``hips_arm`` (its parents stay at rest)."""
    heads = _fk_heads(rig, rot, {})
    shift = hips_arm - heads[:, hips]
    below = _descendants(rig, hips)
    heads[:, below] += shift[:, None, :]
    return heads


def _descendants(rig: _Rig, b: int) -> list[int]:
    out = [b]
    for c, p in enumerate(rig.parents):
        if p in out:
            out.append(c)
    return out


def _leg_length(rig: _Rig, index: dict, bone_map: BoneMap) -> float:
    h, k, a = (rig.rest[index[bone_map.bones[f"left_{j}"]], :3, 3] for j in ("hip", "knee", "ankle"))
    return float(np.linalg.norm(k - h) + np.linalg.norm(a - k))


def _contact_weights(planted, frame_ids, goal, pin: bool) -> np.ndarray:
    """IK weight per frame (F,): 1 in contact, fading out over BLEND_FRAMES; ``pin`` also holds
    ``goal`` (modified in place) at its interval mean, so the foot cannot slide at all."""
    n = len(planted)
    weight = np.zeros(n)
    for start, stop in frame_runs(planted, frame_ids):
        if pin:
            goal[start:stop] = goal[start:stop].mean(axis=0)
        for i in range(max(0, start - BLEND_FRAMES), min(n, stop + BLEND_FRAMES)):
            w = 1.0 if start <= i < stop else 1.0 - (start - i if i < start else i - stop + 1) / (BLEND_FRAMES + 1)
            weight[i] = max(weight[i], w)
    return weight


def _pin_foot(rig, rot, heads, ids, weight, target) -> int:
    """Move the ankle towards ``target`` (F, 3) by ``weight`` with a two-bone IK on thigh and shin."""
    hip, knee, ankle = ids
    active = weight > 0
    if not active.any():
        return 0
    goal = heads[:, ankle] + weight[:, None] * (target - heads[:, ankle])
    r1, r2 = two_bone_ik(heads[:, hip], heads[:, knee], heads[:, ankle], goal)
    sel = np.flatnonzero(active)
    chain_thigh = _chain(rig, hip, knee)
    chain_shin = _chain(rig, knee, ankle)
    for bone in chain_thigh:
        rot[sel, bone] = r1[sel] @ rot[sel, bone]
    for bone in chain_shin:
        rot[sel, bone] = r2[sel] @ r1[sel] @ rot[sel, bone]
    return int(active.sum())


def _chain(rig: _Rig, top: int, below: int) -> list[int]:
    """Bones from ``top`` down to, not including, ``below`` (twist bones in between come along)."""
    chain, b = [], rig.parents[below]
    while b >= 0 and b != top:
        chain.append(b)
        b = rig.parents[b]
    return [top] + chain[::-1]


def bases(rig: _Rig, rot: np.ndarray, heads: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pose-bone basis (quaternions (F, B, 4), locations (F, B, 3)) from posed rotations and heads."""
    n, nb = rot.shape[:2]
    posed = np.tile(np.eye(4), (n, nb, 1, 1))
    posed[..., :3, :3], posed[..., :3, 3] = rot, heads
    quats = np.empty((n, nb, 4))
    locs = np.empty((n, nb, 3))
    for b, p in enumerate(rig.parents):
        if p < 0:
            local = np.linalg.inv(rig.rest[b])[None] @ posed[:, b]
        else:
            rel = np.linalg.inv(rig.rest[p]) @ rig.rest[b]
            local = np.linalg.inv(rel)[None] @ np.linalg.inv(posed[:, p]) @ posed[:, b]
        u, _, vt = np.linalg.svd(local[:, :3, :3])
        quats[:, b] = bake._quats(u @ vt)
        locs[:, b] = local[:, :3, 3]
    return quats, locs


def _constrained(arm, mapped: list[str]) -> bool:
    """Whether a mapped bone or one of its ancestors has constraints (a generated control rig)."""
    for name in mapped:
        pb = arm.pose.bones[name]
        while pb is not None:
            if pb.constraints:
                return True
            pb = pb.parent
    return False


def bases_evaluated(arm, rig: _Rig, rot: np.ndarray, heads: np.ndarray, mapped: list[str]):
    """Pose bases through Blender's own evaluation, for rigs whose parents are constrained.

    For each frame the mapped bones are set parents first with ``PoseBone.matrix`` (which reads
    the evaluated parent, constraints included) and the view layer is updated in between; the
    resulting ``matrix_basis`` are returned like :func:`bases`. Slower (one update per bone depth
    and frame), but exact where a pure hierarchy is not (Rigify controls: MCH parents that follow
    the torso in location only, IK/FK switches).
    """
    from mathutils import Matrix
    index = {n: i for i, n in enumerate(rig.names)}
    order = sorted(mapped, key=lambda n: len(arm.pose.bones[n].parent_recursive))
    n = rot.shape[0]
    quats = np.tile(np.array([1.0, 0.0, 0.0, 0.0]), (n, len(rig.names), 1))
    locs = np.zeros((n, len(rig.names), 3))
    view_layer = bpy.context.view_layer
    for pb in arm.pose.bones:
        pb.rotation_mode = "QUATERNION"
        pb.matrix_basis = Matrix.Identity(4)
    levels: dict[int, list[str]] = {}
    for name in order:       # bones at one depth are set together, then evaluated once
        levels.setdefault(len(arm.pose.bones[name].parent_recursive), []).append(name)
    for f in range(n):
        for depth in sorted(levels):
            for name in levels[depth]:
                b = index[name]
                target = np.eye(4)
                target[:3, :3], target[:3, 3] = rot[f, b], heads[f, b]
                arm.pose.bones[name].matrix = Matrix(target.tolist())
            view_layer.update()
        for name in order:
            basis = arm.pose.bones[name].matrix_basis
            b = index[name]
            quats[f, b] = basis.to_quaternion()
            locs[f, b] = basis.to_translation()
    for pb in arm.pose.bones:
        pb.matrix_basis = Matrix.Identity(4)
    return quats, locs


# --- Blender side ---------------------------------------------------------------------------

def retarget(results, arm, bone_map: str | BoneMap = "auto", person_id: int | None = None,
             capture_name: str = "WHAM capture", frame_start: int = 1, feet: str = "follow",
             scene=None) -> RetargetResult:
    """Bake person ``person_id`` of ``results`` onto armature object ``arm`` as a new Action.

    Everything is checked before the armature is touched; on failure nothing is changed.
    """
    if arm is None or getattr(arm, "type", None) != "ARMATURE":
        raise RetargetError(f"{getattr(arm, 'name', arm)!r} is not an armature object")
    bmap = bone_map if isinstance(bone_map, BoneMap) else choose_map(arm, bone_map)
    pid, source = source_motion(results, person_id)
    bmap = replace(bmap, bones=with_fingers(bmap.bones, results.persons[pid].pose_hands is not None))
    scene = scene or bpy.context.scene
    rig, rot, heads, scale, pinned = solve(arm, source, bmap, feet)
    index = {n: i for i, n in enumerate(rig.names)}
    mapped = [b for b in rig.names if b in bmap.bones.values()]
    if _constrained(arm, mapped):
        quats, locs = bases_evaluated(arm, rig, rot, heads, mapped)
    else:
        quats, locs = bases(rig, rot, heads)
    hips = bmap.bones["pelvis"]
    frames = (frame_start + source.frame_ids).astype(np.float64)
    interp = bake.key_interpolation(source.frame_ids, interpolate_gaps=True)
    channels = {}
    for name in rig.names:
        b = index[name]
        if name in bmap.bones.values():
            channels[name] = bake.Channels(make_continuous(quats[:, b]), locs[:, b] if name == hips else None)
    action_name = f"{capture_name} P{pid} retarget"
    with scene_mod.Transaction(scene):
        scene_mod.set_frame_timing(scene, source.fps, frame_start, int(source.frame_ids.max()) + 1)
        for pb in arm.pose.bones:                       # unmapped bones at rest
            pb.location = (0.0, 0.0, 0.0)
            pb.rotation_quaternion = (1.0, 0.0, 0.0, 0.0)
            pb.rotation_euler = (0.0, 0.0, 0.0)
            pb.scale = (1.0, 1.0, 1.0)
        previous = None
        if arm.animation_data is not None:
            previous = arm.animation_data.action
            arm.animation_data.action = None
        if bmap.name == "rigify_generated":      # the FK controls only drive the limbs in FK
            for pb in arm.pose.bones:
                if "IK_FK" in pb.keys():
                    pb["IK_FK"] = 1.0
        writer = bake.keyframe_channels(arm, channels, frames, interp, action_name)
        if previous is not None and previous.name == action_name and previous.users == 0:
            bpy.data.actions.remove(previous)       # a re-run replaces its own earlier result
            writer.action.name = action_name
        arm["wham_retarget_map"] = json.dumps(bmap.to_json())
        arm["wham_person"] = int(pid)
        scene.frame_set(int(frames[0]))
    return RetargetResult(arm.name, writer.action.name, bmap, (int(frames[0]), int(frames[-1])), scale,
                          mapped, pinned, pid)


# --- loading the user's rig -----------------------------------------------------------------

def load_rig(path, armature_name: str = "", scene=None):
    """Bring the armature (and the meshes it deforms) from a .blend, .fbx or .glb into the scene."""
    path = Path(path).expanduser()
    if not path.is_file():
        raise RetargetError(f"rig file not found: {path}")
    suffix = path.suffix.lower()
    if suffix not in (".blend", ".fbx", ".glb", ".gltf"):
        raise RetargetError(f"rig file {path.name}: give a .blend, .fbx or .glb")
    scene = scene or bpy.context.scene
    before = set(bpy.data.objects)
    try:
        if suffix == ".blend":
            with bpy.data.libraries.load(str(path), link=False) as (src, dst):
                dst.objects = list(src.objects)
            for obj in dst.objects:
                if obj is not None and obj.name not in scene.collection.objects:
                    scene.collection.objects.link(obj)
        elif suffix == ".fbx":
            bpy.ops.import_scene.fbx(filepath=str(path))
        else:
            bpy.ops.import_scene.gltf(filepath=str(path))
    except (RuntimeError, OSError) as exc:
        raise RetargetError(f"could not read rig {path.name}: {str(exc).strip().splitlines()[-1]}") from exc
    new = [o for o in bpy.data.objects if o not in before]
    return pick_armature(new, armature_name, path.name)


def pick_armature(objects, armature_name: str = "", where: str = "the scene"):
    arms = [o for o in objects if o.type == "ARMATURE"]
    if armature_name:
        hit = [a for a in arms if a.name == armature_name]
        if not hit:
            raise RetargetError(f"no armature {armature_name!r} in {where} (it has {sorted(a.name for a in arms)})")
        return hit[0]
    if not arms:
        raise RetargetError(f"no armature in {where}")
    if len(arms) > 1:
        raise RetargetError(f"{where} holds {len(arms)} armatures ({sorted(a.name for a in arms)}): pass --armature")
    return arms[0]


@dataclass
class RigExport:
    """What core/export/export.py needs to export a retargeted rig with a preset (duck-types BakedCapture)."""

    collection_name: str
    armature_names: list[str]
    frame_range: tuple[int, int]
    objects: list = field(default_factory=list)
    camera_name: str | None = None
    mesh_names: list[str] = field(default_factory=list)


def rig_export(arm, result: RetargetResult) -> RigExport:
    meshes = [o for o in bpy.data.objects if o.type == "MESH" and (
        o.parent == arm or any(m.type == "ARMATURE" and m.object == arm for m in o.modifiers))]
    return RigExport(result.action_name.rsplit(" P", 1)[0], [arm.name], result.frame_range,
                     [arm] + meshes, None, [m.name for m in meshes])
