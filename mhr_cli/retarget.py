"""Standard skeletons and a T-pose rest: a :class:`~mhr_cli.rigpose.RigPose` re-expressed, exactly.

``retarget(rig, skeleton, rest)`` keeps the joints that the target skeleton has (renamed:
Mixamo, Unity Humanoid, SMPL's 24 joints) and folds the others into them:

* every kept joint keeps its **world transform** in every frame (its local transform is taken
  relative to its nearest kept ancestor, so a folded joint's rotation moves into the kept
  joints below it); a kept joint placed by a folded joint that rotates (e.g. Mixamo's ``Spine``
  above MHR's ``c_spine0``) gets an animated translation, which BVH writes as position channels;
* the **skin weights** of a folded joint go to the joint it folds into (its nearest kept
  ancestor, or the map's choice, e.g. SMPL's fingers into ``left_hand``); where the folded
  joint moved differently from that joint the mesh deforms differently, and
  :func:`fold_error` measures by how much (the largest vertex distance over the frames);
* ``rest="tpose"``: the rest (the joints' default transforms: BVH's zero pose, glTF's node
  TRS, UsdSkel's ``restTransforms``) becomes a T-pose (arms straight and horizontal, legs
  straight down) of the animation's own skeleton (its bone lengths at the first frame); the
  animation's world transforms are unchanged and the skin keeps MHR's own bind (so skinning
  stays exact).

Each map lists ``(MHR joint, target name)`` in the target's order (parents first).
"""
from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from mhr_cli.errors import InvalidOutput, MhrWarning
from mhr_cli.kinematics import LocalTRS, compose_world
from mhr_cli.rigpose import JointTracks, RigMesh, RigPose
from mhr_cli.rotations import continuous_quaternions, matrix_to_euler_xyz, matrix_to_quaternion

SKELETONS = ("mhr", "mixamo", "unity", "smpl")
RESTS = ("model", "tpose")


@dataclass(frozen=True)
class SkeletonMap:
    """A target skeleton: which MHR joint each of its joints is, and where folded weights go."""

    name: str
    joints: tuple[tuple[str, str], ...]          # (MHR joint, target joint name), target order
    fold: dict[str, str] = field(default_factory=dict)   # MHR joint → MHR joint its weights go to

    @property
    def mhr_names(self) -> list[str]:
        return [m for m, _ in self.joints]

    @property
    def target_names(self) -> list[str]:
        return [t for _, t in self.joints]


def _sides(items: list[tuple[str, str]]) -> list[tuple[str, str]]:
    """Left then right versions of side-less entries: ``{s}`` → l/r, ``{S}`` → Left/Right."""
    out = []
    for s, S in (("l", "Left"), ("r", "Right")):
        out += [(m.format(s=s), t.format(S=S)) for m, t in items]
    return out


def _mixamo() -> SkeletonMap:
    p = "mixamorig:"
    trunk = [("root", "Hips"), ("c_spine1", "Spine"), ("c_spine2", "Spine1"), ("c_spine3", "Spine2"),
             ("c_neck", "Neck"), ("c_head", "Head"), ("c_head_null", "HeadTop_End"),
             ("l_eye", "LeftEye"), ("r_eye", "RightEye")]
    arm = [("{s}_clavicle", "{S}Shoulder"), ("{s}_uparm", "{S}Arm"), ("{s}_lowarm", "{S}ForeArm"),
           ("{s}_wrist", "{S}Hand")]
    for f, F in (("thumb", "Thumb"), ("index", "Index"), ("middle", "Middle"), ("ring", "Ring"), ("pinky", "Pinky")):
        arm += [(f"{{s}}_{f}{k}", f"{{S}}Hand{F}{k}") for k in (1, 2, 3)] + [(f"{{s}}_{f}_null", f"{{S}}Hand{F}4")]
    leg = [("{s}_upleg", "{S}UpLeg"), ("{s}_lowleg", "{S}Leg"), ("{s}_talocrural", "{S}Foot"),
           ("{s}_ball", "{S}ToeBase")]
    joints = trunk + _sides(arm) + _sides(leg)
    return SkeletonMap("mixamo", tuple((m, p + t) for m, t in joints))


def _unity() -> SkeletonMap:
    trunk = [("root", "Hips"), ("c_spine1", "Spine"), ("c_spine2", "Chest"), ("c_spine3", "UpperChest"),
             ("c_neck", "Neck"), ("c_head", "Head"), ("c_jaw", "Jaw"), ("l_eye", "LeftEye"), ("r_eye", "RightEye")]
    arm = [("{s}_clavicle", "{S}Shoulder"), ("{s}_uparm", "{S}UpperArm"), ("{s}_lowarm", "{S}LowerArm"),
           ("{s}_wrist", "{S}Hand")]
    for f, F in (("thumb", "Thumb"), ("index", "Index"), ("middle", "Middle"), ("ring", "Ring"), ("pinky", "Little")):
        arm += [(f"{{s}}_{f}{k}", f"{{S}}{F}{part}") for k, part in ((1, "Proximal"), (2, "Intermediate"),
                                                                     (3, "Distal"))]
    leg = [("{s}_upleg", "{S}UpperLeg"), ("{s}_lowleg", "{S}LowerLeg"), ("{s}_talocrural", "{S}Foot"),
           ("{s}_ball", "{S}Toes")]
    return SkeletonMap("unity", tuple(trunk + _sides(arm) + _sides(leg)))


SMPL_JOINTS = ("pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle",
               "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head",
               "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
               "left_hand", "right_hand")


def _smpl() -> SkeletonMap:
    mhr = {"pelvis": "root", "spine1": "c_spine1", "spine2": "c_spine2", "spine3": "c_spine3", "neck": "c_neck",
           "head": "c_head"}
    for s, side in (("l", "left"), ("r", "right")):
        mhr.update({f"{side}_hip": f"{s}_upleg", f"{side}_knee": f"{s}_lowleg", f"{side}_ankle": f"{s}_talocrural",
                    f"{side}_foot": f"{s}_ball", f"{side}_collar": f"{s}_clavicle", f"{side}_shoulder": f"{s}_uparm",
                    f"{side}_elbow": f"{s}_lowarm", f"{side}_wrist": f"{s}_wrist", f"{side}_hand": f"{s}_middle1"})
    # SMPL's hand joint moves the whole hand beyond the knuckles: every finger's skin follows it
    fold = {f"{s}_{f}{k}": f"{s}_middle1" for s in ("l", "r") for f in ("thumb", "index", "ring", "pinky")
            for k in ("1", "2", "3", "_null")}
    return SkeletonMap("smpl", tuple((mhr[n], n) for n in SMPL_JOINTS), fold)


MAPS = {"mixamo": _mixamo(), "unity": _unity(), "smpl": _smpl()}


def skeleton_map(name: str, joint_names: list[str]) -> SkeletonMap:
    """The map ``name`` (``mhr``: every joint as it is), checked against a rig's joints."""
    if name == "mhr":
        return SkeletonMap("mhr", tuple((n, n) for n in joint_names))
    if name not in MAPS:
        raise InvalidOutput(f"unknown skeleton '{name}' (use {', '.join(SKELETONS)})")
    smap = MAPS[name]
    missing = [m for m in smap.mhr_names if m not in joint_names]
    if missing:
        raise InvalidOutput(f"the {name} skeleton needs the MHR joint '{missing[0]}', which this rig does not have")
    return smap


# -- world transforms ---------------------------------------------------------------------

@dataclass(frozen=True)
class World:
    """World rotation, position and uniform scale of every joint and frame."""

    R: np.ndarray   # (F, J, 3, 3)
    p: np.ndarray   # (F, J, 3)
    s: np.ndarray   # (F, J)

    def take(self, idx: np.ndarray) -> "World":
        return World(self.R[:, idx], self.p[:, idx], self.s[:, idx])


def world_of(tracks: JointTracks) -> World:
    """The world transforms the tracks carry."""
    return World(tracks.world_rotation, tracks.world_translation, tracks.world_scale)


def local_tracks(world: World, parents: np.ndarray, rest_rotation: np.ndarray | None = None) -> JointTracks:
    """Local TRS of world transforms under ``parents`` (−1: root, local = world).

    ``euler`` is the rotation after the joint's rest rotation ``rest_rotation`` ``(J, 3, 3)``
    (the rest's local rotation plays the part of a pre-rotation; zero at rest).
    """
    F, J = world.s.shape
    R = np.empty((F, J, 3, 3))
    t = np.empty((F, J, 3))
    s = np.empty((F, J))
    for j, par in enumerate(parents):
        if par < 0:
            R[:, j], t[:, j], s[:, j] = world.R[:, j], world.p[:, j], world.s[:, j]
            continue
        RpT = np.swapaxes(world.R[:, par], -1, -2)
        R[:, j] = RpT @ world.R[:, j]
        t[:, j] = np.einsum("fab,fb->fa", RpT, world.p[:, j] - world.p[:, par]) / world.s[:, par, None]
        s[:, j] = world.s[:, j] / world.s[:, par]
    pre = R[:1] if rest_rotation is None else rest_rotation[None]
    euler = matrix_to_euler_xyz(np.swapaxes(pre, -1, -2) @ R)
    return JointTracks(t, R, continuous_quaternions(matrix_to_quaternion(R)), s, euler, world.R, world.p, world.s)


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking direction ``a`` to direction ``b`` (3,)."""
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    v, c = np.cross(a, b), float(a @ b)
    if c < -1.0 + 1e-12:   # opposite: half a turn about any perpendicular axis
        axis = np.cross(a, [1.0, 0.0, 0.0])
        axis = axis if np.linalg.norm(axis) > 1e-6 else np.cross(a, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + K + K @ K / (1.0 + c)


TPOSE_BONES = tuple(
    [(f"{s}_{a}", f"{s}_{b}", (x, 0.0, 0.0)) for s, x in (("l", 1.0), ("r", -1.0))
     for a, b in (("uparm", "lowarm"), ("lowarm", "wrist"), ("wrist", "middle1"))]
    + [(f"{s}_{a}", f"{s}_{b}", (0.0, -1.0, 0.0)) for s in ("l", "r")
       for a, b in (("upleg", "lowleg"), ("lowleg", "talocrural"))])


def tpose(names: list[str], parents: np.ndarray, rest: World) -> World:
    """The rest turned into a T-pose: each bone of :data:`TPOSE_BONES` (parents first) swung to
    its direction (arms along ±X, legs down −Y) with the smallest rotation, its subtree with it."""
    index = {n: i for i, n in enumerate(names)}
    missing = [a for a, b, _ in TPOSE_BONES for n in (a, b) if n not in index]
    if missing:
        raise InvalidOutput(f"--rest tpose needs the MHR joint '{missing[0]}', which this rig does not have")
    R, p = rest.R[0].copy(), rest.p[0].copy()
    J = len(names)
    below = np.zeros((J, J), bool)   # below[j, k]: k is j or under it
    for k in range(J):
        j = k
        while j >= 0:
            below[j, k] = True
            j = int(parents[j])
    for a, b, direction in TPOSE_BONES:
        ia, ib = index[a], index[b]
        S = _rotation_between(p[ib] - p[ia], np.asarray(direction))
        sub = below[ia]
        R[sub] = S @ R[sub]
        p[sub] = p[ia] + (p[sub] - p[ia]) @ S.T
    return World(R[None], p[None], rest.s[:1].copy())


# -- skin ---------------------------------------------------------------------------------

def _remap_skin(mesh: RigMesh, new_index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Skin indices through ``new_index`` (old joint → new joint), duplicates merged, heaviest first."""
    idx = new_index[mesh.skin_indices]
    w = np.where(mesh.skin_weights > 0, mesh.skin_weights, 0).astype(np.float64)
    V, K = idx.shape
    order = np.argsort(idx, axis=1, kind="stable")
    idx, w = np.take_along_axis(idx, order, 1), np.take_along_axis(w, order, 1)
    for k in range(K - 1, 0, -1):
        same = (idx[:, k] == idx[:, k - 1])
        w[:, k - 1] += np.where(same, w[:, k], 0.0)
        w[:, k] = np.where(same, 0.0, w[:, k])
    order = np.argsort(-w, axis=1, kind="stable")
    idx, w = np.take_along_axis(idx, order, 1), np.take_along_axis(w, order, 1)
    idx = np.where(w > 0, idx, 0)
    total = w.sum(axis=1, keepdims=True)
    w = (w / np.where(total > 0, total, 1.0)).astype(np.float32)
    return idx.astype(np.int32), w


def _skinning(world: World, inverse_bind: np.ndarray) -> np.ndarray:
    """``world · bind⁻¹`` per frame and joint, the 3×4 part ``(F, J, 3, 4)``."""
    M = np.zeros(world.s.shape + (4, 4))
    M[..., :3, :3] = world.R * world.s[..., None, None]
    M[..., :3, 3] = world.p
    M[..., 3, 3] = 1.0
    return (M @ inverse_bind[None])[..., :3, :]


def fold_error(mesh: RigMesh, world: World, inverse_bind: np.ndarray, fold_to: np.ndarray,
               block: int = 16) -> tuple[float, int, int]:
    """Largest distance (cm) between a vertex skinned with the original joints and with the folded
    ones, over every frame: (distance, frame, vertex). ``fold_to[j]`` is the joint j's weights go to."""
    J = len(fold_to)
    folded = np.flatnonzero(fold_to != np.arange(J))
    w = np.where(mesh.skin_weights > 0, mesh.skin_weights, 0).astype(np.float64)
    touched = np.isin(mesh.skin_indices, folded) & (w > 0)
    rows = np.flatnonzero(touched.any(axis=1))
    if not len(rows):
        return 0.0, 0, 0
    idx, w = mesh.skin_indices[rows], w[rows] * touched[rows]
    base = mesh.points[rows]
    W = mesh.weights
    constant = np.all(W == W[:1], axis=0)
    deltas = [m.dense(mesh.num_vertices)[rows] if len(m.indices) else None for m in mesh.morphs]
    const_shape = base.copy()
    varying = []
    for k, d in enumerate(deltas):
        if d is None or not np.any(d):
            continue
        if constant[k]:
            const_shape += W[0, k] * d
        else:
            varying.append((k, sp.csr_matrix(d.reshape(-1, 1))))
    D = sp.hstack([v for _, v in varying]).tocsr() if varying else None
    cols = [k for k, _ in varying]
    worst, at_f, at_v = 0.0, 0, 0
    F = world.s.shape[0]
    for f0 in range(0, F, block):
        f1 = min(F, f0 + block)
        A = _skinning(World(world.R[f0:f1], world.p[f0:f1], world.s[f0:f1]), inverse_bind)
        diff = A - A[:, fold_to]                                     # (f, J, 3, 4), zero for kept joints
        # Σ_k w_k (A_jk − A_fold(jk)), per vertex, then applied to (x, 1)
        Dw = np.zeros((f1 - f0, len(rows), 3, 4))
        for k in range(idx.shape[1]):
            Dw += w[None, :, k, None, None] * diff[:, idx[:, k]]
        x = np.broadcast_to(const_shape, (f1 - f0,) + const_shape.shape).copy()
        if D is not None:
            x += (D @ W[f0:f1, cols].T).T.reshape(f1 - f0, -1, 3)
        e = (Dw[..., :3] @ x[..., None])[..., 0] + Dw[..., 3]
        n = np.linalg.norm(e, axis=-1)
        k = int(np.argmax(n))
        if n.flat[k] > worst:
            worst, at_f, at_v = float(n.flat[k]), f0 + k // n.shape[1], int(rows[k % n.shape[1]])
    return worst, at_f, at_v


# -- the transform ----------------------------------------------------------------------------

def _kept_hierarchy(parents: np.ndarray, keep: np.ndarray, skeleton: str,
                    target_names: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """The kept joints' new parents, and each old joint's nearest kept ancestor (itself when kept, -1 above)."""
    new_of = {int(j): k for k, j in enumerate(keep)}

    def kept_ancestor(a: int) -> int:
        while a >= 0 and a not in new_of:
            a = int(parents[a])
        return a

    nearest = np.array([kept_ancestor(j) for j in range(len(parents))], np.int64)
    new_parents = np.full(len(keep), -1, np.int32)
    for k, j in enumerate(keep):
        a = kept_ancestor(int(parents[j]))
        new_parents[k] = new_of[a] if a >= 0 else -1
        if a >= 0 and new_of[a] > k:
            raise InvalidOutput(f"the {skeleton} skeleton lists {target_names[k]} before its parent")
    return new_parents, nearest


def _fold_targets(names: list[str], nearest: np.ndarray, keep: np.ndarray, fold: dict[str, str]) -> np.ndarray:
    """The joint each MHR joint's skin goes to: its nearest kept ancestor unless the map folds it elsewhere."""
    index = {n: i for i, n in enumerate(names)}
    fold_to = nearest.copy()
    for m, target in fold.items():
        if m in index and target in index:
            fold_to[index[m]] = index[target]
    # joints above the kept root (MHR's body_world) carry no skin; fold them to the first kept joint
    fold_to[fold_to < 0] = keep[0]
    return fold_to


def _tpose_rest_world(rig: RigPose, names: list[str], parents: np.ndarray) -> Any:
    """The T-pose of the animation's own skeleton (its first frame's bone lengths) in the rest's orientation,
    placed where the rest is (the roots and their children keep the rest's translation)."""
    depth = np.zeros(len(names), np.int64)
    for j in range(len(names)):
        depth[j] = 0 if parents[j] < 0 else depth[parents[j]] + 1
    t = np.where((depth >= 2)[None, :, None], rig.pose.translation[:1], rig.rest.translation)
    own = compose_world(parents, LocalTRS(t, rig.rest.rotation, rig.pose.scale[:1]))
    return tpose(names, parents, World(own.rotation, own.translation, own.scale))


def _folded_meshes(rig: RigPose, pose_world: Any, fold_to: np.ndarray, new_index: np.ndarray
                   ) -> tuple[dict, tuple]:
    """Each LOD's skin on the kept joints, and the worst vertex error the folding causes (cm, frame, vertex, lod)."""
    meshes, worst = {}, (0.0, 0, 0, None)
    for lod, mesh in rig.meshes.items():
        if np.array_equal(fold_to, np.arange(len(fold_to))):     # nothing folded: the skin as it is
            meshes[lod] = mesh
            continue
        si, sw = _remap_skin(mesh, new_index)
        meshes[lod] = dataclasses.replace(mesh, skin_indices=si, skin_weights=sw)
        err = fold_error(mesh, pose_world, rig.inverse_bind, fold_to)
        if err[0] > worst[0]:
            worst = (*err, lod)
    return meshes, worst


def retarget(rig: RigPose, skeleton: str = "mhr", rest: str = "model") -> RigPose:
    """``rig`` on the ``skeleton`` (mhr|mixamo|unity|smpl) with the ``rest`` (model|tpose); see the module."""
    if rest not in RESTS:
        raise InvalidOutput(f"unknown rest '{rest}' (use {', '.join(RESTS)})")
    if skeleton == "mhr" and rest == "model":
        return rig
    smap = skeleton_map(skeleton, rig.joint_names)
    names = list(rig.joint_names)
    index = {n: i for i, n in enumerate(names)}
    parents = np.asarray(rig.parents)
    keep = np.array([index[m] for m in smap.mhr_names], np.int64)
    new_parents, nearest = _kept_hierarchy(parents, keep, skeleton, smap.target_names)
    fold_to = _fold_targets(names, nearest, keep, smap.fold)
    pose_world = world_of(rig.pose)
    rest_world = _tpose_rest_world(rig, names, parents) if rest == "tpose" else world_of(rig.rest)
    rest_tracks = local_tracks(rest_world.take(keep), new_parents)
    pose_tracks = local_tracks(pose_world.take(keep), new_parents, rest_tracks.rotation[0])
    new_of = {int(j): k for k, j in enumerate(keep)}
    new_index = np.array([new_of[int(a)] for a in fold_to], np.int64)
    meshes, worst = _folded_meshes(rig, pose_world, fold_to, new_index)
    folded = [names[j] for j in range(len(names)) if fold_to[j] != j]
    record = {"name": smap.name, "rest": rest, "joints": len(keep), "folded": len(folded)}
    if rig.meshes:
        record["max_vertex_error_mm"] = round(10.0 * worst[0], 4)
    if folded and rig.meshes and worst[0] > 0:
        warnings.warn(f"{rig.source}: the {smap.name} skeleton folds {len(folded)} MHR joints into their neighbours; "
                      f"the skin moves by up to {10.0 * worst[0]:.2f} mm against MHR's (vertex {worst[2]}, "
                      f"frame {worst[1]}{f', LOD{worst[3]}' if len(rig.meshes) > 1 else ''})", MhrWarning, stacklevel=2)
    provenance = dict(rig.provenance)
    provenance["skeleton"] = record
    # the rest's local rotations play the part of pre-rotations: ``euler`` is measured from them (FBX PreRotation)
    return dataclasses.replace(
        rig, joint_names=smap.target_names, parents=new_parents, pre_rotations=rest_tracks.rotation[0],
        bind_world=rig.bind_world[keep], inverse_bind=rig.inverse_bind[keep], rest=rest_tracks, pose=pose_tracks,
        meshes=meshes, provenance=provenance)
