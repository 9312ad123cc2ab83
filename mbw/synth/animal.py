"""A procedurally animated quadruped: its skeleton, body radii and a walking gait on a curved path.

The animal lives in a z-up world (metres, ground plane ``z = 0``). Its body frame has x forward,
y to the left and z up. Every frame it walks along a smooth, turning path; the four legs step
with phase-shifted swing/stance cycles solved by two-link inverse kinematics, the body bobs and
sways, the spine bends into turns, the neck and head look around and bob, and the tail swings.
"""

from __future__ import annotations

import numpy as np

from mbw.skeleton import Skeleton
from mbw.synth.motion import apply_rotation, rot_x, rot_y, rot_z, smooth_noise, two_link_ik, walk_path
from mbw.synth.render import Body, twin_textures

JOINT_NAMES: tuple[str, ...] = (
    "nose", "left_ear", "right_ear", "neck", "withers", "tail_base", "tail_mid", "tail_tip",
    "front_left_shoulder", "front_left_elbow", "front_left_paw",
    "front_right_shoulder", "front_right_elbow", "front_right_paw",
    "back_left_hip", "back_left_knee", "back_left_paw",
    "back_right_hip", "back_right_knee", "back_right_paw",
)
J = {name: i for i, name in enumerate(JOINT_NAMES)}

#: bones as (parent, child) joint indices; the order is the order of :data:`BONE_RADII`.
BONES: tuple[tuple[int, int], ...] = (
    (J["neck"], J["nose"]),                    # head
    (J["neck"], J["left_ear"]),
    (J["neck"], J["right_ear"]),
    (J["withers"], J["neck"]),                 # neck
    (J["withers"], J["tail_base"]),            # torso
    (J["tail_base"], J["tail_mid"]),
    (J["tail_mid"], J["tail_tip"]),
    (J["withers"], J["front_left_shoulder"]),
    (J["front_left_shoulder"], J["front_left_elbow"]),
    (J["front_left_elbow"], J["front_left_paw"]),
    (J["withers"], J["front_right_shoulder"]),
    (J["front_right_shoulder"], J["front_right_elbow"]),
    (J["front_right_elbow"], J["front_right_paw"]),
    (J["tail_base"], J["back_left_hip"]),
    (J["back_left_hip"], J["back_left_knee"]),
    (J["back_left_knee"], J["back_left_paw"]),
    (J["tail_base"], J["back_right_hip"]),
    (J["back_right_hip"], J["back_right_knee"]),
    (J["back_right_knee"], J["back_right_paw"]),
)

#: (B, 2) capsule radius in metres at the parent and at the child end of each bone.
BONE_RADII: np.ndarray = np.array([
    (0.085, 0.040), (0.030, 0.014), (0.030, 0.014), (0.100, 0.080), (0.165, 0.140),
    (0.035, 0.026), (0.026, 0.013),
    (0.080, 0.066), (0.062, 0.040), (0.036, 0.030),
    (0.080, 0.066), (0.062, 0.040), (0.036, 0.030),
    (0.095, 0.076), (0.072, 0.045), (0.036, 0.030),
    (0.095, 0.076), (0.072, 0.045), (0.036, 0.030),
])

#: per bone: True when the bone's texture frame is referenced to the body's forward axis (legs,
#: ears, hanging roughly vertically), False when referenced to the world's up axis.
BONE_VERTICAL: np.ndarray = np.array([False, True, True, False, False, False, False]
                                     + [True] * 12)

LEFT_RIGHT: tuple[tuple[int, int], ...] = (
    (J["left_ear"], J["right_ear"]),
    (J["front_left_shoulder"], J["front_right_shoulder"]),
    (J["front_left_elbow"], J["front_right_elbow"]),
    (J["front_left_paw"], J["front_right_paw"]),
    (J["back_left_hip"], J["back_right_hip"]),
    (J["back_left_knee"], J["back_right_knee"]),
    (J["back_left_paw"], J["back_right_paw"]),
)

# Rest pose in the body frame (x forward, y left, z up; metres; ground at z = 0).
_REST = {
    "nose": (0.74, 0.0, 0.66), "left_ear": (0.50, 0.065, 0.85), "right_ear": (0.50, -0.065, 0.85),
    "neck": (0.49, 0.0, 0.72), "withers": (0.30, 0.0, 0.55), "tail_base": (-0.32, 0.0, 0.52),
    "tail_mid": (-0.52, 0.0, 0.43), "tail_tip": (-0.70, 0.0, 0.31),
}
_PAW_HEIGHT = 0.03  # paw joint height above the ground during stance (the paw sphere's radius)
#: leg -> (root joint name, (x, y, z) of the shoulder/hip, segment lengths, knee sign,
#: (walk phase offset, trot phase offset)). Walk: lateral sequence BL, FL, BR, FR a quarter
#: cycle apart; trot: diagonal pairs (BL+FR, BR+FL) together.
_LEGS = {
    "front_left": ("shoulder", (0.27, 0.11, 0.40), (0.20, 0.20), -1.0, (0.25, 0.5)),
    "front_right": ("shoulder", (0.27, -0.11, 0.40), (0.20, 0.20), -1.0, (0.75, 1.0)),
    "back_left": ("hip", (-0.29, 0.11, 0.42), (0.22, 0.22), 1.0, (0.0, 0.0)),
    "back_right": ("hip", (-0.29, -0.11, 0.42), (0.22, 0.22), 1.0, (0.5, 0.5)),
}
#: speeds (m/s) between which the walk turns into a trot
TROT_SPEEDS = (0.72, 0.86)
_KNEE = {"shoulder": "elbow", "hip": "knee"}


def _is_front(name: str) -> bool:
    return name.startswith("front") or name in ("nose", "left_ear", "right_ear", "neck", "withers")


def quadruped_skeleton() -> Skeleton:
    """The 20-joint quadruped skeleton (names, bones, left/right pairs)."""
    return Skeleton(names=JOINT_NAMES, bones=BONES, pairs=LEFT_RIGHT)


def quadruped_body(rng: np.random.Generator) -> Body:
    """The quadruped's look: radii, texture frames, tints (darker paws, tail tip, ears, nose)."""
    names = JOINT_NAMES
    tint = np.ones((len(BONES), 3))
    for k, (_, j) in enumerate(BONES):
        if names[j].endswith("paw"):
            tint[k] = (0.8, 0.78, 0.75)
        elif names[j] in ("tail_tip", "left_ear", "right_ear"):
            tint[k] = (0.55, 0.5, 0.48)
        elif names[j] == "nose":
            tint[k] = (0.95, 0.9, 0.88)
    return Body(bones=np.asarray(BONES), radii=BONE_RADII,
                vertical=BONE_VERTICAL, tint=tint,
                tex_offset=twin_textures(rng.uniform(0.0, 256.0, (len(BONES), 2)), np.asarray(BONES),
                                         quadruped_skeleton().flip_permutation()),
                forward_joints=(J["tail_base"], J["withers"]))


def animate_quadruped(frames: int, rng: np.random.Generator, fps: float = 30.0,
                      arena: float = 1.1) -> np.ndarray:
    """World joints (N, P, 3) in metres of a quadruped walking for ``frames`` frames.

    Deterministic given ``rng``. The walk stays roughly within ``arena`` metres of the origin.
    """
    t = np.arange(frames) / fps
    pos, heading, rate, speed = walk_path(rng, t, fps, arena)
    n = frames
    # Gait: a walk that turns into a trot when the animal speeds up; frequency follows speed,
    # the stride is what keeps a stance paw still on the ground.
    trot = np.clip((speed - TROT_SPEEDS[0]) / (TROT_SPEEDS[1] - TROT_SPEEDS[0]), 0.0, 1.0)
    trot = trot * trot * (3.0 - 2.0 * trot)
    freq = 1.35 * np.sqrt(speed / 0.62) * (1.0 + 0.2 * trot)
    phase = np.cumsum(freq / fps) + rng.uniform(0.0, 1.0)
    duty = 0.62 - 0.1 * trot
    stride = speed * duty / freq
    bob = 0.012 * np.cos(4.0 * np.pi * phase)
    body = {k: np.broadcast_to(np.asarray(v, float), (n, 3)).copy() for k, v in _REST.items()}
    body["tail_base"][:, 2] += bob
    body["withers"][:, 2] += bob

    # Neck and head: look around, into the turn, sniff the ground now and then, bob with the gait.
    neck_yaw = 0.22 * smooth_noise(rng, t, (0.05, 0.25)) + 0.25 * rate
    neck_pitch = 0.18 + 0.22 * smooth_noise(rng, t, (0.03, 0.15)) + 0.03 * np.sin(4 * np.pi * phase)
    head_yaw = 0.35 * smooth_noise(rng, t, (0.08, 0.4))
    head_pitch = 0.15 * smooth_noise(rng, t, (0.1, 0.5)) - 0.5 * neck_pitch
    r_neck = np.einsum("nij,njk->nik", rot_z(neck_yaw), rot_y(neck_pitch))
    withers = body["withers"]
    neck = withers + apply_rotation(r_neck, body["neck"] - np.asarray(_REST["withers"]))
    r_head = np.einsum("nij,njk->nik", rot_z(neck_yaw + head_yaw),
                       rot_y(neck_pitch + head_pitch))
    for name in ("nose", "left_ear", "right_ear"):
        off = np.asarray(_REST[name]) - np.asarray(_REST["neck"])
        body[name] = neck + apply_rotation(r_head, np.broadcast_to(off, (n, 3)))
    ear_twitch = 0.015 * smooth_noise(rng, t, (0.3, 1.0))
    body["left_ear"][:, 2] += ear_twitch
    body["right_ear"][:, 2] -= ear_twitch
    body["neck"] = neck

    # Tail: swings side to side with the gait (a travelling wave), lifts and drops slowly.
    wag = 0.30 + 0.15 * smooth_noise(rng, t, (0.02, 0.1))
    lift = 0.25 * smooth_noise(rng, t, (0.03, 0.2))
    a1 = wag * np.sin(2 * np.pi * phase)
    a2 = wag * np.sin(2 * np.pi * phase - 1.2)
    base = body["tail_base"]
    r1 = np.einsum("nij,njk->nik", rot_z(a1), rot_y(-lift))
    mid = base + apply_rotation(r1, np.broadcast_to(np.subtract(_REST["tail_mid"], _REST["tail_base"]), (n, 3)))
    r2 = np.einsum("nij,njk->nik", rot_z(a1 + a2), rot_y(-1.3 * lift))
    tip = mid + apply_rotation(r2, np.broadcast_to(np.subtract(_REST["tail_tip"], _REST["tail_mid"]), (n, 3)))
    body["tail_mid"], body["tail_tip"] = mid, tip

    # Legs: stance moves the paw backwards at body speed, swing brings it forward in an arc.
    for leg, (root_kind, root_xyz, lengths, sign, (walk_off, trot_off)) in _LEGS.items():
        root = np.broadcast_to(np.asarray(root_xyz, float), (n, 3)).copy()
        root[:, 2] += bob
        ph = np.mod(phase + walk_off + (trot_off - walk_off) * trot, 1.0)
        stance = ph < duty
        s_st = ph / duty
        s_sw = np.clip((ph - duty) / (1.0 - duty), 0.0, 1.0)
        ease = s_sw * s_sw * (3.0 - 2.0 * s_sw)
        x = np.where(stance, 0.5 - s_st, -0.5 + ease) * stride + root_xyz[0] + 0.02
        z = np.where(stance, 0.0, 0.075 * np.sin(np.pi * s_sw)) + _PAW_HEIGHT
        target = np.stack([x, np.full(n, root_xyz[1] * 1.05), z], -1)
        knee, paw = two_link_ik(root, target, lengths, sign)
        body[f"{leg}_{root_kind}"] = root
        body[f"{leg}_{_KNEE[root_kind]}"] = knee
        body[f"{leg}_paw"] = paw

    local = np.stack([body[name] for name in JOINT_NAMES], 1)  # (N, P, 3)
    # Spine bends into the turn (plus a little lateral sway with the gait): the front half
    # (head, neck, front legs) and the back half (tail, hind legs) each turn rigidly about the
    # body centre, so bone lengths of the limbs, head and tail are kept.
    bend = 0.22 * rate + 0.04 * np.sin(2 * np.pi * phase)
    anchor = np.array([_REST["withers"][0] if _is_front(name) else _REST["tail_base"][0]
                       for name in JOINT_NAMES])
    ang = bend[:, None] * anchor[None] / 0.3  # (N, P)
    c, s = np.cos(ang), np.sin(ang)
    x, y = local[..., 0], local[..., 1]
    local = np.stack([c * x - s * y, s * x + c * y, local[..., 2]], -1)
    # Body frame -> world: heading, a little roll and pitch with the gait.
    roll = 0.025 * np.sin(2 * np.pi * phase) - 0.05 * rate
    pitch = 0.015 * np.sin(4 * np.pi * phase)
    r_body = np.einsum("nij,njk,nkl->nil", rot_z(heading), rot_x(roll), rot_y(pitch))
    world = np.einsum("nij,npj->npi", r_body, local)
    world[..., :2] += pos[:, None, :]
    return world
