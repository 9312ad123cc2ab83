"""A procedurally animated person: 17 joints in the Human3.6M order, body radii and a motion script.

The person lives in the same z-up world as the quadruped (metres, ground ``z = 0``); the body
frame has x forward, y to the left and z up. The motion is a script of activities, each lasting
1.5-5 s and blended smoothly into the next: *walking* along a wandering path (legs stepping with
swing/stance cycles solved by two-link inverse kinematics, arms swinging against the legs, the
pelvis bobbing, swaying and twisting), *turning* on the spot, *gesturing* (one or both arms
raised, pointing and waving) and *crouching* (a squat with the feet on the ground, the torso
leaning forward and the arms reaching out). The head looks around throughout.
"""

from __future__ import annotations

import numpy as np

from mbw.skeleton import Skeleton
from mbw.synth.motion import apply_rotation, rot_x, rot_y, rot_z, smooth_noise, two_link_ik, walk_path
from mbw.synth.render import Body, twin_textures

#: the Human3.6M 17-joint order (``Hip, RHip, RKnee, RFoot, LHip, LKnee, LFoot, Spine, Thorax,
#: Neck/Nose, Head, LShoulder, LElbow, LWrist, RShoulder, RElbow, RWrist``).
JOINT_NAMES: tuple[str, ...] = (
    "hip", "right_hip", "right_knee", "right_foot", "left_hip", "left_knee", "left_foot",
    "spine", "thorax", "neck_nose", "head", "left_shoulder", "left_elbow", "left_wrist",
    "right_shoulder", "right_elbow", "right_wrist",
)
J = {name: i for i, name in enumerate(JOINT_NAMES)}

#: bones as (parent, child) joint indices (the Human3.6M kinematic tree); the order is the order
#: of :data:`BONE_RADII`.
BONES: tuple[tuple[int, int], ...] = (
    (0, 1), (1, 2), (2, 3), (0, 4), (4, 5), (5, 6), (0, 7), (7, 8), (8, 9), (9, 10),
    (8, 11), (11, 12), (12, 13), (8, 14), (14, 15), (15, 16),
)

#: (B, 2) capsule radius in metres at the parent and at the child end of each bone.
BONE_RADII: np.ndarray = np.array([
    (0.100, 0.085), (0.080, 0.055), (0.050, 0.040),
    (0.100, 0.085), (0.080, 0.055), (0.050, 0.040),
    (0.125, 0.135), (0.135, 0.100), (0.055, 0.060), (0.095, 0.085),
    (0.060, 0.055), (0.048, 0.038), (0.036, 0.030),
    (0.060, 0.055), (0.048, 0.038), (0.036, 0.030),
])

#: per bone: the bone's texture frame is referenced to the body's lateral axis (bones that are
#: roughly vertical: legs, torso, neck, head, arms) rather than to the world's up axis.
BONE_VERTICAL: np.ndarray = np.array([False, True, True, False, True, True, True, True, True, True,
                                      False, True, True, False, True, True])

LEFT_RIGHT: tuple[tuple[int, int], ...] = (
    (J["left_hip"], J["right_hip"]), (J["left_knee"], J["right_knee"]),
    (J["left_foot"], J["right_foot"]), (J["left_shoulder"], J["right_shoulder"]),
    (J["left_elbow"], J["right_elbow"]), (J["left_wrist"], J["right_wrist"]),
)

ACTIVITIES: tuple[str, ...] = ("walk", "turn", "gesture", "crouch")

_HIP_HEIGHT = 0.93  # pelvis height standing, metres
_HIP_HALF_WIDTH = 0.12
_THIGH, _SHIN = 0.44, 0.44
_ANKLE = 0.08  # ankle joint height above the ground in stance
_UPPER_ARM, _FOREARM = 0.28, 0.25
#: torso offsets from the pelvis centre (torso frame): spine, thorax; then from the thorax
_SPINE, _THORAX = np.array([0.0, 0.0, 0.23]), np.array([0.0, 0.0, 0.48])
_NECK_NOSE, _HEAD = np.array([0.06, 0.0, 0.13]), np.array([-0.03, 0.0, 0.24])
_SHOULDER = np.array([-0.01, 0.17, -0.03])  # left; the right mirrors y
_CROUCH_DROP = 0.42  # metres the pelvis drops in a full squat
_STEP_FREQ = 0.95  # strides per second at 1.2 m/s


def human_skeleton() -> Skeleton:
    """The 17-joint Human3.6M skeleton (names, bones, left/right pairs)."""
    return Skeleton(names=JOINT_NAMES, bones=BONES, pairs=LEFT_RIGHT)


def human_body(rng: np.random.Generator) -> Body:
    """The person's look: skin on the head and forearms, a shirt on the torso and upper arms,
    trousers on the legs (tints over the shared coat texture)."""
    shirt = rng.uniform(0.55, 1.0, 3)
    trousers = rng.uniform(0.35, 0.7, 3)
    skin = np.array([1.0, 0.82, 0.68]) * rng.uniform(0.6, 1.0)
    tint = np.empty((len(BONES), 3))
    for k, (i, j) in enumerate(BONES):
        names = (JOINT_NAMES[i], JOINT_NAMES[j])
        if names[1] in ("head", "neck_nose") or names[1].endswith("wrist"):
            tint[k] = skin
        elif names[1].endswith(("knee", "foot")) or names[1].endswith("hip"):
            tint[k] = trousers
        else:
            tint[k] = shirt
    return Body(bones=np.asarray(BONES), radii=BONE_RADII, vertical=BONE_VERTICAL, tint=tint,
                tex_offset=twin_textures(rng.uniform(0.0, 256.0, (len(BONES), 2)), np.asarray(BONES),
                                         human_skeleton().flip_permutation()),
                forward_joints=(J["right_hip"], J["left_hip"]))


def activity_script(frames: int, rng: np.random.Generator, fps: float = 30.0) -> np.ndarray:
    """(N, 4) smooth activity weights (walk, turn, gesture, crouch) summing to 1 per frame.

    Activities last 1.5-5 s each (walking a little longer), never the same twice in a row, and
    blend into each other over about half a second."""
    n = frames
    hard = np.zeros((n, len(ACTIVITIES)))
    i, last = 0, -1
    while i < n:
        choices = [a for a in range(len(ACTIVITIES)) if a != last]
        a = int(rng.choice(choices, p=_activity_odds(choices)))
        dur = int(round(fps * rng.uniform(1.5, 5.0) * (1.4 if a == 0 else 1.0)))
        hard[i:i + dur, a] = 1.0
        i, last = i + dur, a
    # blend: a Gaussian of 0.25 s std along time (edges repeat)
    sigma = 0.25 * fps
    half = int(3 * sigma)
    k = np.exp(-0.5 * (np.arange(-half, half + 1) / sigma) ** 2)
    k /= k.sum()
    padded = np.pad(hard, ((half, half), (0, 0)), mode="edge")
    soft = np.stack([np.convolve(padded[:, a], k, mode="valid") for a in range(hard.shape[1])], -1)
    return soft / soft.sum(-1, keepdims=True)


def _activity_odds(choices: list[int]) -> np.ndarray:
    odds = np.array([2.0 if a == 0 else 1.0 for a in choices])
    return odds / odds.sum()


def _arm(shoulder: np.ndarray, side: float, flex: np.ndarray, abd: np.ndarray,
         elbow: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Elbow and wrist (N, 3) in the torso frame of an arm hanging from ``shoulder`` (N, 3):
    ``flex`` swings it forward, ``abd`` raises it sideways (``side`` +1 left, -1 right),
    ``elbow`` bends the forearm forward (radians, (N,) each)."""
    down = np.broadcast_to(np.array([0.0, 0.0, -1.0]), shoulder.shape)
    r_up = np.einsum("nij,njk->nik", rot_x(side * abd), rot_y(-flex))
    r_fore = np.einsum("nij,njk->nik", rot_x(side * abd), rot_y(-(flex + elbow)))
    el = shoulder + _UPPER_ARM * apply_rotation(r_up, down)
    return el, el + _FOREARM * apply_rotation(r_fore, down)


def animate_human(frames: int, rng: np.random.Generator, fps: float = 30.0,
                  arena: float = 1.2) -> np.ndarray:
    """World joints (N, 17, 3) in metres of a person walking, turning, gesturing and crouching.

    Deterministic given ``rng``; the path stays roughly within ``arena`` metres of the origin.
    """
    n = frames
    t = np.arange(n) / fps
    act = activity_script(n, rng, fps)
    w_walk, w_turn, w_gest, w_crouch = act.T
    _, path_heading, path_rate, path_speed = walk_path(rng, t, fps, arena, speed=(1.1, 0.25, 0.6, 1.6),
                                                       turn=0.5)
    # Turning on the spot: a slow spin one way or the other, changing now and then.
    spin = 1.1 * np.tanh(2.0 * smooth_noise(rng, t, (0.02, 0.08)))
    speed = path_speed * w_walk
    rate = np.where(w_walk > 0.05, path_rate, 0.0) * w_walk + spin * w_turn
    heading = path_heading[0] + np.concatenate([[0.0], np.cumsum(rate[:-1]) / fps])
    # Steer back towards the arena when walking: reuse the path's steering on our own position.
    pos = np.zeros((n, 2))
    pos[0] = rng.uniform(-0.3, 0.3, 2) * arena
    for i in range(n - 1):
        p = pos[i]
        r = float(np.linalg.norm(p))
        err = np.angle(np.exp(1j * (np.arctan2(-p[1], -p[0]) - heading[i])))
        heading[i + 1:] += 1.2 * err * min(r / arena, 1.5) ** 2 * w_walk[i] / fps
        pos[i + 1] = p + speed[i] / fps * np.array([np.cos(heading[i]), np.sin(heading[i])])

    # Gait phase advances with speed; the stride keeps a stance foot still on the ground.
    freq = _STEP_FREQ * np.sqrt(np.maximum(speed, 0.05) / 1.2)
    freq = np.maximum(freq, 0.5 * _STEP_FREQ * w_turn)  # small steps when turning on the spot
    phase = np.cumsum(freq / fps) + rng.uniform(0.0, 1.0)
    duty = 0.6
    stride = speed * duty / np.maximum(freq, 1e-6)
    lift = 0.1 * np.clip(w_walk + 0.5 * w_turn, 0.0, 1.0)
    gait = np.clip(w_walk, 0.0, 1.0)
    crouch = w_crouch * np.clip(0.75 + 0.25 * smooth_noise(rng, t, (0.1, 0.4)), 0.4, 1.0)

    pelvis = np.zeros((n, 3))
    pelvis[:, 2] = _HIP_HEIGHT - _CROUCH_DROP * crouch + gait * 0.02 * np.cos(4 * np.pi * phase) \
        + 0.01 * smooth_noise(rng, t, (0.1, 0.3))
    pelvis[:, 1] = 0.025 * gait * np.sin(2 * np.pi * phase) + 0.03 * (1 - gait) * smooth_noise(
        rng, t, (0.05, 0.2))
    twist = 0.12 * gait * np.sin(2 * np.pi * phase)
    r_pelvis = rot_z(twist)
    out = {"hip": pelvis}
    for side, name in ((1.0, "left"), (-1.0, "right")):
        hip = pelvis + apply_rotation(r_pelvis, np.broadcast_to([0.0, side * _HIP_HALF_WIDTH, 0.0], (n, 3)))
        ph = np.mod(phase + (0.0 if side > 0 else 0.5), 1.0)
        stance = ph < duty
        s_st = ph / duty
        s_sw = np.clip((ph - duty) / (1.0 - duty), 0.0, 1.0)
        ease = s_sw * s_sw * (3.0 - 2.0 * s_sw)
        x = np.where(stance, 0.5 - s_st, -0.5 + ease) * stride + 0.03 + 0.12 * crouch
        z = _ANKLE + np.where(stance, 0.0, lift * np.sin(np.pi * s_sw))
        target = np.stack([x, hip[:, 1] * 1.02 + side * 0.04 * crouch, z], -1)
        knee, foot = two_link_ik(hip, target, (_THIGH, _SHIN), 1.0)
        out[f"{name}_hip"], out[f"{name}_knee"], out[f"{name}_foot"] = hip, knee, foot

    # Upper body in the torso frame: counter-twist to the pelvis, lean forward in a crouch.
    lean = 0.05 + 0.55 * crouch + 0.04 * smooth_noise(rng, t, (0.05, 0.3)) + 0.05 * gait
    r_torso = np.einsum("nij,njk,nkl->nil", rot_z(-0.6 * twist + 0.1 * smooth_noise(rng, t, (0.05, 0.3))),
                        rot_y(lean), rot_x(0.04 * smooth_noise(rng, t, (0.05, 0.3))))

    def torso(offset: np.ndarray) -> np.ndarray:
        return pelvis + apply_rotation(r_torso, np.broadcast_to(offset, (n, 3)))

    out["spine"], out["thorax"] = torso(_SPINE), torso(_THORAX)
    head_yaw = 0.5 * smooth_noise(rng, t, (0.05, 0.3))
    head_pitch = 0.15 * smooth_noise(rng, t, (0.05, 0.3)) - 0.5 * lean + 0.1
    r_head = np.einsum("nij,njk,nkl->nil", r_torso, rot_z(head_yaw), rot_y(head_pitch))
    out["neck_nose"] = out["thorax"] + apply_rotation(r_head, np.broadcast_to(_NECK_NOSE, (n, 3)))
    out["head"] = out["thorax"] + apply_rotation(r_head, np.broadcast_to(_HEAD, (n, 3)))

    # Arms: swing against the legs when walking, reach forward in a crouch, gesture when asked.
    # which arm(s) gesture, drawn per gesture bout: 0 left, 1 right, 2 both
    bout = np.cumsum(np.r_[0, np.diff((w_gest > 0.5).astype(int)) > 0])
    choice = rng.integers(0, 3, bout.max() + 1)[bout]
    for side, name, k in ((1.0, "left", 0), (-1.0, "right", 1)):
        g = w_gest * ((choice == k) | (choice == 2))
        swing = 0.35 * gait * np.sin(2 * np.pi * phase + (np.pi if side > 0 else 0.0))
        wave = np.sin(2 * np.pi * rng.uniform(1.2, 2.0) * t + rng.uniform(0, 6.3))
        flex = 0.05 + swing + 0.9 * crouch + g * (1.0 + 0.45 * smooth_noise(rng, t, (0.1, 0.4)))
        abd = 0.12 + 0.05 * smooth_noise(rng, t, (0.05, 0.2)) + g * (0.5 + 0.35 * smooth_noise(
            rng, t, (0.1, 0.4)))
        elbow = 0.25 + 0.15 * gait + 0.3 * crouch + g * (0.9 + 0.45 * wave)
        shoulder = torso(_THORAX + _SHOULDER * np.array([1.0, side, 1.0]))
        el_local, wr_local = _arm(np.zeros((n, 3)), side, flex, abd, elbow)
        out[f"{name}_shoulder"] = shoulder
        out[f"{name}_elbow"] = shoulder + apply_rotation(r_torso, el_local)
        out[f"{name}_wrist"] = shoulder + apply_rotation(r_torso, wr_local)

    local = np.stack([out[name] for name in JOINT_NAMES], 1)  # (N, 17, 3) body frame
    world = np.einsum("nij,npj->npi", rot_z(heading), local)
    world[..., :2] += pos[:, None, :]
    return world
