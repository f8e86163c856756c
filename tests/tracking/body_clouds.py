"""Clouds sampled from a posed soft-object body, as a stereo rig at ``viewpoint`` would see them (tests)."""

from dataclasses import replace

import numpy as np

from app.synth_motion import load_clip, shape_path, synth_motion
from tracking.body import BodyModel
from tracking.model_files import MOCAP_DIR
from tracking.rotations import (
    axis_rotation,
    euler_to_quaternion,
    quaternion_multiply,
    quaternion_to_euler,
    unwrap_euler,
)
from tracking.skeleton import forward_kinematics, generic_skeleton


def visible_cloud(body, g, angles, rng, viewpoint, n=2500, noise_m=0.01):
    """Skin points whose outward normal faces ``viewpoint`` (a crude visibility test), with noise.

    g: (6,) global pose; angles: (J, 3); viewpoint: (3,) world metres → (≤ n, 3) points.
    """
    pts, part = body.sample_skin(g, angles, 2 * n, rng)
    _, grad = body.field_and_gradient(g, angles, pts, part)
    normals = -grad / np.linalg.norm(grad, axis=1, keepdims=True)
    facing = np.sum(normals * (np.asarray(viewpoint) - pts), axis=1) > 0
    pts = pts[facing][:n]
    return pts + rng.normal(scale=noise_m, size=pts.shape)


def outline_rays(body, g, angles, viewpoint, step_rad=0.0018, max_rays=400):
    """Unit directions (≤ max_rays, 3) from ``viewpoint`` through the outline of the body's silhouette, as
    camera 0's foreground outline gives them: rays on a grid of ``step_rad`` (a pixel of the sample rig's
    camera) about the line of sight to the
    root cast onto the skin mesh (Open3D), the hitting rays with a missing 4-neighbour, evenly thinned."""
    import open3d as o3d

    from app.synth_scene import body_scene

    mesh = body.skin_mesh(g, angles, voxel_m=0.01)
    scene = body_scene(mesh.vertices, mesh.triangles)
    viewpoint = np.asarray(viewpoint, dtype=float)
    ahead = np.array([g[0], g[1], 0.9]) - viewpoint
    ahead /= np.linalg.norm(ahead)
    right = np.cross(ahead, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, ahead)
    span = np.arange(-0.35, 0.35, step_rad)
    x, y = np.meshgrid(span, span)
    rays = ahead + x[..., None] * right + y[..., None] * up
    rays /= np.linalg.norm(rays, axis=2, keepdims=True)
    cast = np.concatenate([np.broadcast_to(viewpoint, rays.shape), rays], axis=2).reshape(-1, 6)
    hit = np.isfinite(scene.cast_rays(o3d.core.Tensor(cast.astype(np.float32)))["t_hit"].numpy()).reshape(x.shape)
    # between each hitting ray and a missing 4-neighbour: where the silhouette's edge lies
    pairs = [(hit[:, :-1] & ~hit[:, 1:], rays[:, :-1], rays[:, 1:]),
             (~hit[:, :-1] & hit[:, 1:], rays[:, 1:], rays[:, :-1]),
             (hit[:-1] & ~hit[1:], rays[:-1], rays[1:]), (~hit[:-1] & hit[1:], rays[1:], rays[:-1])]
    edge = np.concatenate([0.5 * (a[m] + b[m]) for m, a, b in pairs])
    edge /= np.linalg.norm(edge, axis=1, keepdims=True)
    return edge[::-(-len(edge) // max_rays)] if len(edge) else edge


def model_sequence(counts, *, height_m, seed, travel_m, root_z_m, heading, phase0, phase_step):
    """Frames of the generic skeleton (scaled to ``height_m``) posed by the multi model's mean style of its
    first two cycles at phases phase0 + phase_step·t, the root moving ``travel_m`` along x at ``root_z_m`` with
    ``heading``; frame t's cloud ``counts[t]`` skin points with 1 cm noise, or for a count −n ≤ 0, n outliers
    3–4 m from the root. Returns the model, the body, the clouds, G (T, 6), μ (T,), α (m,)."""
    from tracking.motion_model import load_motion_model

    model = load_motion_model("multi")
    skeleton = generic_skeleton(height_m)
    body = BodyModel(skeleton)
    rng = np.random.default_rng(seed)
    t_count = len(counts)
    g = np.zeros((t_count, 6))
    g[:, 0] = np.linspace(0, travel_m, t_count)
    g[:, 2] = root_z_m
    g[:, 5] = heading
    mu = phase0 + phase_step * np.arange(t_count)
    alpha = model.cycle_coefficients[:2].mean(axis=0)
    angles = model.joint_angles(model.theta(mu, alpha), skeleton)
    clouds = []
    for t, n in enumerate(counts):
        if n <= 0:
            clouds.append(g[t, :3] + rng.uniform(3.0, 4.0, size=(-n, 3)))
            continue
        pts, _ = body.sample_skin(g[t], angles[t], n, rng)
        clouds.append(pts + rng.normal(scale=0.01, size=pts.shape))
    return model, body, clouds, g, mu, alpha


def turned(motion, yaw):
    """``motion`` turned by ``yaw`` (rad) about the vertical through the world origin."""
    order = motion.skeleton.orders[0]
    q_yaw = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    q_root = quaternion_multiply(q_yaw, euler_to_quaternion(motion.rotations[:, 0], order))
    rotations = motion.rotations.copy()
    rotations[:, 0] = unwrap_euler(quaternion_to_euler(q_root, order), motion.rotations[0, 0])
    return replace(motion, root_positions=motion.root_positions @ axis_rotation(2, yaw).T, rotations=rotations)


def _dressed_and_seen(motion, viewpoint, n, seed, outlines=False):
    """``motion`` moved 1.5 m along +Y, dressed in the soft-object body on its own skeleton and seen from
    ``viewpoint`` (:func:`visible_cloud`, ≤ n points a frame): clouds, true joints (T, J, 3), joint names;
    with ``outlines``, then the outline rays of every frame (:func:`outline_rays`)."""
    g, angles = motion.global_poses(), motion.rotations
    g[:, :2] += [0.0, 1.5]
    body = BodyModel(motion.skeleton)
    rng = np.random.default_rng(seed)
    clouds = [visible_cloud(body, g[t], angles[t], rng, viewpoint, n=n) for t in range(motion.n_frames)]
    _, truth = forward_kinematics(motion.skeleton, g, angles)
    if outlines:
        rays = tuple(outline_rays(body, g[t], angles[t], viewpoint) for t in range(motion.n_frames))
        return clouds, truth, motion.skeleton.names, rays
    return clouds, truth, motion.skeleton.names


def sampled_transition(first, second, frames, blend_at, viewpoint, n, fps=14.0, blend_frames=5):
    """Clip ``first`` blending into ``second`` (paths under the shipped mocap folder, e.g. "09/09_02.bvh")
    at ``blend_at``, dressed and seen as in :func:`sampled_walk`. Returns clouds, true joints, joint names,
    true activity per frame."""
    seq = synth_motion(load_clip(MOCAP_DIR / first), fps=fps, frames=frames, other=load_clip(MOCAP_DIR / second),
                       blend_at=blend_at, blend_frames=blend_frames)
    return (*_dressed_and_seen(seq.motion, viewpoint, n, seed=12), seq.activity)


def sampled_walk_outlines(frames, viewpoint, fps=14.0):
    """The outline rays (T × (K_t, 3)) of :func:`sampled_walk`'s frames seen from ``viewpoint``."""
    seq = synth_motion(load_clip(MOCAP_DIR / "07" / "07_03.bvh"), fps=fps, frames=frames, start_s=0.4)
    return _dressed_and_seen(shape_path(seq.motion), viewpoint, 1, seed=11, outlines=True)[3]


def sampled_walk(frames, viewpoint, n, fps=14.0, treadmill=False, yaw=0.0, turn_deg=0.0):
    """CMU 07_03 (walking) resampled to ``fps`` from 0.4 s on (in place with ``treadmill``; bent into an arc
    turning by ``turn_deg`` degrees; turned by ``yaw`` rad from its +X course), moved 1.5 m along +Y,
    dressed in the soft-object body with the subject's own skeleton, and seen from ``viewpoint``
    (:func:`visible_cloud`, ≤ n points a frame, 1 cm noise, seed 11). Returns clouds T × (≤ n, 3), true
    joints (T, J, 3), joint names, true phases (T,)."""
    seq = synth_motion(load_clip(MOCAP_DIR / "07" / "07_03.bvh"), fps=fps, frames=frames, start_s=0.4)
    m = turned(shape_path(seq.motion, treadmill=treadmill, turn_deg=turn_deg), yaw)
    return (*_dressed_and_seen(m, viewpoint, n, seed=11), seq.phase)
