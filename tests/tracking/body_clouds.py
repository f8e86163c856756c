"""Clouds sampled from a posed soft-object body, as a stereo rig at ``viewpoint`` would see them (tests)."""

import numpy as np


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
