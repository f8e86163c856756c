"""Procedural textures of the synthetic scene: value noise, the body's clothes, the floor and the back wall.

All textures are deterministic functions of a position and a seed, so the same seed gives the same
pixels. The body's texture is a function of each skin vertex's position *in its part's bone frame*
(``SkinMesh.vertex_local``) and of the part, so it is fixed to the body and moves with it; the room's is
a function of world coordinates.

Value noise: random values on an integer lattice (a 64-bit integer hash of the cell corner and the seed,
SplitMix64 finaliser) blended by smoothstep-weighted multilinear interpolation; a fractal sum of octaves
halves the cell and the amplitude at each octave. Albedos are linear RGB reflectances in [0, 1].
"""

from __future__ import annotations

import numpy as np

_PRIMES = np.array([0x9E3779B185EBCA87, 0xC2B2AE3D27D4EB4F, 0x165667B19E3779F9], dtype=np.uint64)


def _hash01(cells: np.ndarray, seed: int) -> np.ndarray:
    """(N, D) int64 lattice cells → (N,) uniform values in [0, 1), a pure function of the cell and seed."""
    with np.errstate(over="ignore"):
        h = np.full(cells.shape[0], np.uint64(seed & 0xFFFFFFFFFFFFFFFF) * np.uint64(0xD6E8FEB86659FD93),
                    dtype=np.uint64)
        for d in range(cells.shape[1]):
            h ^= cells[:, d].astype(np.uint64) * _PRIMES[d]
            h = (h ^ (h >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        h = (h ^ (h >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        h ^= h >> np.uint64(31)
    return (h >> np.uint64(11)).astype(np.float64) * (1.0 / 2**53)


def value_noise(points: np.ndarray, cell_m: float, seed: int) -> np.ndarray:
    """One octave of value noise. points: (N, D) metres, D ≤ 3 → (N,) in [0, 1]."""
    q = np.asarray(points, dtype=np.float64) / cell_m
    n, dims = q.shape
    if n == 0:
        return np.zeros(0)
    base = np.floor(q)
    f = q - base
    f = f * f * (3.0 - 2.0 * f)
    cells = base.astype(np.int64)
    lo = cells.min(axis=0)
    extent = cells.max(axis=0) - lo + 2
    table = None
    if np.prod(extent.astype(float)) <= max(4 * n, 4096):
        # hash the lattice once over the points' bounding box, then look values up (same values as hashing
        # each corner: the table holds exactly _hash01 of every cell)
        grid = np.stack(np.meshgrid(*[np.arange(e) for e in extent], indexing="ij"), axis=-1).reshape(-1, dims)
        table = _hash01(grid + lo, seed).reshape(tuple(extent))
        rel = cells - lo
    out = np.zeros(n)
    for corner in range(1 << dims):
        offset = [(corner >> d) & 1 for d in range(dims)]
        weight = np.ones(n)
        for d in range(dims):
            weight *= f[:, d] if offset[d] else 1.0 - f[:, d]
        if table is not None:
            out += weight * table[tuple(rel[:, d] + offset[d] for d in range(dims))]
        else:
            out += weight * _hash01(cells + np.array(offset, dtype=np.int64), seed)
    return out


def fractal_noise(points: np.ndarray, cell_m: float, seed: int, octaves: int = 3,
                  persistence: float = 0.5) -> np.ndarray:
    """Sum of ``octaves`` octaves of value noise (cells cell_m, cell_m/2, …; amplitudes 1, persistence, …),
    normalised to [0, 1]. points: (N, D) metres → (N,)."""
    total = np.zeros(len(points))
    amp_sum = 0.0
    for k in range(octaves):
        amp = persistence**k
        total += amp * value_noise(points, cell_m / 2**k, seed * 31 + k)
        amp_sum += amp
    return total / amp_sum


def _contrast(n: np.ndarray, gain: float) -> np.ndarray:
    """Stretch noise around 0.5 by ``gain`` and clip to [0, 1]."""
    return np.clip(0.5 + gain * (n - 0.5), 0.0, 1.0)


# clothes by body-part family: shirt, trousers, skin, shoes (linear RGB)
PALETTE = {
    "shirt": np.array([0.55, 0.18, 0.12]),
    "trousers": np.array([0.16, 0.22, 0.45]),
    "skin": np.array([0.62, 0.42, 0.32]),
    "shoes": np.array([0.25, 0.22, 0.2]),
}


def part_family(name: str) -> str:
    """Which garment covers a body part, from its name (e.g. ``left_thigh`` → trousers)."""
    n = name.lower()
    if any(k in n for k in ("head", "neck", "hand", "forearm", "lowerarm", "fore_arm")):
        return "skin"
    if any(k in n for k in ("foot", "feet", "toe", "shoe")):
        return "shoes"
    if any(k in n for k in ("pelvis", "hip", "thigh", "shin", "leg", "calf", "knee")):
        return "trousers"
    return "shirt"


TEXTURE_MIDDLE = 0.6  # the body texture's middle shade, about which ``contrast`` scales it


def body_albedo(vertex_local: np.ndarray, vertex_part: np.ndarray, part_names: tuple[str, ...],
                seed: int, contrast: float = 1.0) -> np.ndarray:
    """Albedo (V, 3) of skin vertices from their part-frame positions (V, 3) m and part indices (V,).

    Each garment's colour is modulated by high-contrast fractal noise (cells 5, 2.5, 1.25 cm of nearly
    equal weight — 1.25 cm is about 2 px at 3.5 m for the default camera, so a stereo window of 7 px sees
    several blobs) and by random 8 cm blotches, both seeded per part, so that stereo finds texture
    everywhere on the body and neighbouring parts do not share a pattern. ``contrast`` scales the pattern's
    swing about its middle shade (1: as above; 0: each garment one plain colour, which stereo cannot match).
    """
    local = np.asarray(vertex_local, dtype=np.float64)
    parts = np.asarray(vertex_part, dtype=np.int64)
    out = np.empty((local.shape[0], 3))
    rng = np.random.default_rng(seed)
    tints = rng.uniform(0.8, 1.2, size=(max(len(part_names), 1), 3))
    for p in np.unique(parts):
        sel = parts == p
        pts = local[sel]
        name = part_names[p] if 0 <= p < len(part_names) else ""
        base = PALETTE[part_family(name)] * (tints[p] if 0 <= p < len(tints) else 1.0)
        fine = _contrast(fractal_noise(pts, 0.05, seed * 1009 + int(p), octaves=3, persistence=0.8), 3.2)
        blot = value_noise(pts, 0.08, seed * 2003 + int(p) + 7) > 0.55
        shade = (0.35 + 0.9 * fine) * np.where(blot, 1.0, 0.6)
        shade = TEXTURE_MIDDLE + contrast * (shade - TEXTURE_MIDDLE)
        out[sel] = np.clip(base[None, :] * shade[:, None], 0.0, 1.0)
    return out


def floor_albedo(xy: np.ndarray, seed: int) -> np.ndarray:
    """Floor tiles (40 cm, dark grout, per-tile tone) with mottled noise. xy: (N, 2) world m → (N, 3)."""
    xy = np.asarray(xy, dtype=np.float64)
    tile = 0.4
    cells = np.floor(xy / tile).astype(np.int64)
    tone = 0.75 + 0.5 * _hash01(cells, seed * 7 + 1)
    frac = xy / tile - np.floor(xy / tile)
    grout = np.any((frac < 0.02) | (frac > 0.98), axis=1)
    mottle = _contrast(fractal_noise(xy, 0.12, seed * 7 + 2, octaves=4), 2.0)
    shade = tone * (0.55 + 0.6 * mottle)
    shade = np.where(grout, 0.25, shade)
    base = np.array([0.42, 0.38, 0.33])
    return np.clip(base[None, :] * shade[:, None], 0.0, 1.0)


def wall_albedo(uz: np.ndarray, seed: int) -> np.ndarray:
    """Back wall: plaster noise plus a few posters. uz: (N, 2) (along-wall m, height m) → (N, 3)."""
    uz = np.asarray(uz, dtype=np.float64)
    plaster = _contrast(fractal_noise(uz, 0.3, seed * 11 + 3, octaves=5), 1.8)
    out = np.array([0.55, 0.52, 0.45])[None, :] * (0.6 + 0.5 * plaster)[:, None]
    rng = np.random.default_rng(seed * 11 + 4)
    for _ in range(6):
        cu, cz = rng.uniform(-4.0, 4.0), rng.uniform(0.9, 2.0)
        hu, hz = rng.uniform(0.25, 0.5), rng.uniform(0.3, 0.5)
        colour = rng.uniform(0.1, 0.8, size=3)
        pattern_seed = int(rng.integers(1 << 30))  # every draw made whatever the pixels, so all cameras agree
        inside = (np.abs(uz[:, 0] - cu) < hu) & (np.abs(uz[:, 1] - cz) < hz)
        if not np.any(inside):
            continue
        pattern = _contrast(fractal_noise(uz[inside], 0.1, pattern_seed, octaves=3), 2.5)
        out[inside] = colour[None, :] * (0.3 + 0.8 * pattern)[:, None]
    return np.clip(out, 0.0, 1.0)
