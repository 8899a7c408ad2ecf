"""Retargeting a clip onto a character's model (paper Fig. 2).

Each model link of the character takes the world direction of the matching
source link while keeping the character's own lengths. A link's twist comes
from a secondary axis: the hip-to-hip line for the pelvis, the limb plane
(elbow or knee) for upper and lower limbs, and the source's own anatomical
frame for the rest. The joint angles are then projected onto the model's
DOF and limits (hinges stay hinges), parent first, so children make up for
what a parent could not do. The root moves like the source's hip centre,
scaled by the leg-length ratio (both worlds Y up, ground at y = 0).

This stage reads poses and writes model angles; it never touches files.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .model import HINGE_PAIRS, BodyModel
from .rotations import angle_between, frame, normalize
from .skeleton import Motion


@dataclass
class Retargeted:
    """A retargeted clip.

    Attributes:
        q: (N, D) model DOF of the character (file units, radians).
        direction_error: role -> (N,) angle in degrees between the
            character's link and the source link, for the links both
            skeletons have (non-degenerate).
        scale: character leg length / source leg length.
    """

    q: np.ndarray
    direction_error: dict[str, np.ndarray]
    scale: float

    def error_summary(self) -> dict:
        """Median, 95th percentile and max error (degrees), per link and over all links."""
        def stats(x):
            return {"median": float(np.median(x)), "p95": float(np.percentile(x, 95)), "max": float(np.max(x))}
        every = np.concatenate(list(self.direction_error.values()))
        return {"all": stats(every), "links": {r: stats(e) for r, e in self.direction_error.items()}}


def hip_centre(model: BodyModel, world_pos: np.ndarray) -> np.ndarray:
    """(N, 3) midpoint of the two hip joints."""
    return world_pos[:, [model.joint["left_thigh"], model.joint["right_thigh"]]].mean(1)


def source_targets(source: BodyModel, target: BodyModel, world_rot: np.ndarray,
                   world_pos: np.ndarray) -> dict[str, np.ndarray]:
    """Desired world anatomical frames (N, 3, 3) of the target's roles from source poses."""
    src_frames = source.anatomical_frames(world_rot)
    fallback = {u: hinge_reference(source, u, world_rot, world_pos)
                for u in src_frames if u.split("_", 1)[-1] in ("upper_arm", "thigh")}
    secondary = source.secondaries(world_rot, world_pos, src_frames, fallback)
    dirs = source.link_directions(world_rot, world_pos)
    out = {}
    for r in target.roles:
        if r not in src_frames:
            continue
        if r in dirs and r in target.axes:
            out[r] = frame(dirs[r], secondary[r]) @ frame(*target.axes[r]).T
        else:  # no usable link on one side: copy the source's anatomical frame
            out[r] = src_frames[r]
    return out


def hinge_reference(model: BodyModel, upper: str, world_rot: np.ndarray, world_pos: np.ndarray) -> np.ndarray:
    """(N, 3) world flexion axis of a limb, learnt from the clip itself.

    A rig's rest pose may not say which way its knees and elbows bend (a
    straight limb has no plane, and rest bone rolls are arbitrary). Real
    limbs flex far more than they hyperextend, so the mean limb-plane normal
    in the upper segment's own frame, weighted by how bent the limb is, is
    the flexion axis; it is then carried by that segment. A clip whose limb
    never bends falls back to the rest-pose convention.
    """
    lower = f"{upper.split('_', 1)[0]}_{HINGE_PAIRS[upper.split('_', 1)[1]]}"
    dirs = model.link_directions(world_rot, world_pos)
    w_upper = world_rot[:, model.joint[upper]]
    if upper in dirs and lower in dirs:
        normal = np.cross(normalize(dirs[upper]), normalize(dirs[lower]))
        local = np.einsum("nba,nb->a", w_upper, normal)
        if np.linalg.norm(local) > 0.05 * len(normal):
            return w_upper @ normalize(local)
    return w_upper @ model.A[upper] @ model.spec[upper].secondary


def retarget(source_motion: Motion, source: BodyModel, target: BodyModel) -> Retargeted:
    """Retarget ``source_motion`` (on ``source``'s skeleton) to ``target``'s model."""
    world_rot, world_pos = source_motion.world()
    targets = source_targets(source, target, world_rot, world_pos)
    scale = target.leg_length / source.leg_length
    # pelvis joint = scaled hip centre + the character's own hip-centre-to-pelvis vector, carried by the pelvis
    rest_pos = target.rest_world_pos[None]
    pelvis_rest = target.rest_world_rot[target.joint["pelvis"]] @ target.A["pelvis"]
    local = pelvis_rest.T @ (rest_pos[0, target.joint["pelvis"]] - hip_centre(target, rest_pos)[0])
    pelvis_pos = hip_centre(source, world_pos) * scale + targets["pelvis"] @ local
    q = target.from_frames(targets, pelvis_pos, directions=source.link_directions(world_rot, world_pos))
    return Retargeted(q, direction_errors(source, (world_rot, world_pos), target, q), scale)


def direction_errors(source: BodyModel, source_pose: tuple[np.ndarray, np.ndarray], target: BodyModel,
                     q: np.ndarray) -> dict[str, np.ndarray]:
    """Per-link angle (degrees, (N,)) between source links and the target's posed links."""
    src, tgt = source.link_directions(*source_pose), target.link_directions(*target.forward(q))
    return {r: np.degrees(angle_between(src[r], tgt[r])) for r in target.roles if r in src and r in tgt}
