"""PCA motion models of gait (paper §3.2, Eq. 1, 5, 6, 9; Fig. 1b, 1c, 4).

A motion vector is one gait cycle (left heel strike to left heel strike, :mod:`tracking.cycles`) sampled
at N phases μ_k = k/N, k = 0…N−1, each sample holding the ndof joint angles below (radians). Stacking
the n training cycles as rows of X (n, N·ndof) and subtracting their mean Θ0, the SVD
``X − Θ0 = U S Vᵀ`` gives the eigenvectors Θ_i (rows of Vᵀ, unit norm, reshaped to (N, ndof)) and the
eigenvalues λ_i = S_i² / (n − 1), descending. The model keeps the smallest m with
``Σ_{i≤m} λ_i / Σ_i λ_i ≥ σ`` (Eq. 5; σ = 0.9 by default, the paper's; the shipped multi-activity
model is built at σ = 0.965, with which the tracker measured better, README "Motion models"). A cycle's
coefficients are its projection ``α_i = ⟨x − Θ0, Θ_i⟩`` (:meth:`MotionModel.project`), each
eigenvector's sign chosen so that its largest entry is positive.

Evaluation at any phase (Eq. 1 / 6)
-----------------------------------
``Θ(μ, α) = Θ0(μ) + Σ_i α_i Θ_i(μ)``. Between samples every stored track is a cyclic cubic Hermite
spline through the samples P_k with the stored derivatives D_k = ∂P/∂μ, which are central finite
differences on the cyclic samples, ``D_k = (P_{k+1} − P_{k−1}) N / 2`` (Fig. 4). With s = N (μ mod 1),
k = ⌊s⌋, u = s − k and h = 1/N:

    P(μ) = h00(u) P_k + h10(u) h D_k + h01(u) P_{k+1} + h11(u) h D_{k+1}
    h00 = 2u³ − 3u² + 1,  h10 = u³ − 2u² + u,  h01 = −2u³ + 3u²,  h11 = u³ − u²

so Θ is C¹ in μ (also across the wrap μ = 1 → 0), passes through the samples, and its analytic
derivative ∂Θ/∂μ = ∂Θ0/∂μ + Σ α_i ∂Θ_i/∂μ (Eq. 9, second formula) is exactly the derivative of the
spline. ∂θ_j/∂α_i = Θ_ij(μ) (Eq. 9, first formula).

Degrees of freedom
------------------
:data:`LOCOMOTION_JOINTS`, all three Euler channels of each (ndof = 48): LeftUpLeg, LeftLeg,
LeftFoot, RightUpLeg, RightLeg, RightFoot (hips, knees, ankles — knee flexion is spread over the three
channels because the BVH joint frames are world-aligned, so all three are kept), LowerBack, Spine,
Spine1, Neck, Neck1, Head, LeftArm, LeftForeArm, RightArm, RightForeArm (shoulders and elbows).
DOF names are ``"<CMU joint>.<world axis>"`` (``"LeftLeg.X"`` is mostly knee flexion).
Left out: the root (its rotation is the global pose G, which the tracker estimates, §4); LHipJoint,
RHipJoint, LeftShoulder, RightShoulder (channels zero throughout); LeftHandIndex1, RightHandIndex1
(constant); the toes, fingers and thumbs (noisy: jumps of 40–360° between frames); the hands (one live
wrist channel, jumps of 15–30° between frames in some clips, and too small to be seen in the stereo).
"""

from __future__ import annotations

import os
import zipfile
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from stereo.errors import InputError
from tracking.cycles import Cycle
from tracking.model_files import resolve_model
from tracking.skeleton import Skeleton

FORMAT_VERSION = 1
_MAGIC = "strider-motion-model"

LOCOMOTION_JOINTS = (
    "LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot",
    "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head",
    "LeftArm", "LeftForeArm", "RightArm", "RightForeArm",
)
ACTIVITY_ORDER = ("walk", "run")


@dataclass(frozen=True)
class MotionModel:
    """A PCA motion model (module docstring). Arrays in radians; phase μ is cyclic with period 1.

    mean: (N, ndof) Θ0 at μ_k = k/N; components: (m, N, ndof) unit-norm Θ_i; mean_dphase,
    components_dphase: the same shapes, ∂/∂μ (1/unit phase); eigenvalues: (M,) all, descending (rad²);
    cycle_*: one entry per training cycle (coefficients (n, m)). dof_orders: the Euler order of each
    DOF's joint in the training skeleton; cycle_label: ``L0``/``R0``… as in :class:`tracking.cycles.Cycle`.
    """

    format_version: int
    dof_names: tuple[str, ...]
    dof_joints: tuple[str, ...]
    dof_axes: tuple[str, ...]
    samples: int
    mean: np.ndarray
    components: np.ndarray
    mean_dphase: np.ndarray
    components_dphase: np.ndarray
    eigenvalues: np.ndarray
    sigma: float
    activities: tuple[str, ...]
    cycle_coefficients: np.ndarray
    cycle_activity: tuple[str, ...]
    cycle_subject: tuple[str, ...]
    cycle_clip: tuple[str, ...]
    cycle_duration_s: np.ndarray
    cycle_speed_mps: np.ndarray
    cycle_leg_length_m: np.ndarray
    dof_orders: tuple[str, ...] = field(default=())
    cycle_label: tuple[str, ...] = field(default=())

    @property
    def n_components(self) -> int:
        return int(self.components.shape[0])

    @property
    def n_dofs(self) -> int:
        return len(self.dof_names)

    @property
    def n_cycles(self) -> int:
        return int(self.cycle_coefficients.shape[0])

    def explained(self) -> np.ndarray:
        """(M,) cumulative fraction of the database σ(m) reached with m = 1…M components (Eq. 5)."""
        total = float(np.sum(self.eigenvalues))
        return np.cumsum(self.eigenvalues) / total if total > 0 else np.ones_like(self.eigenvalues)

    # --- evaluation (Eq. 6, 9) -------------------------------------------------------------------

    def _hermite(self, phase: np.ndarray, derivative: bool) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
        """Indices k, k+1 (T,) and the four Hermite weights (T,) for values or ∂/∂μ at ``phase``."""
        n = self.samples
        s = np.mod(phase, 1.0) * n
        k = np.floor(s).astype(int)
        u = s - k
        k = np.mod(k, n)  # guards against rounding to s == n
        k1 = np.mod(k + 1, n)
        h = 1.0 / n
        if derivative:
            w = [(6 * u**2 - 6 * u) * n, 3 * u**2 - 4 * u + 1, (-6 * u**2 + 6 * u) * n, 3 * u**2 - 2 * u]
        else:
            w = [2 * u**3 - 3 * u**2 + 1, (u**3 - 2 * u**2 + u) * h, -2 * u**3 + 3 * u**2, (u**3 - u**2) * h]
        return k, k1, w

    def _interpolate(self, values: np.ndarray, slopes: np.ndarray, phase: np.ndarray,
                     derivative: bool) -> np.ndarray:
        """Spline of (..., N, ndof) samples at (T,) phases → (..., T, ndof) (or its μ-derivative)."""
        k, k1, w = self._hermite(phase, derivative)
        w = [x[:, None] for x in w]
        return (w[0] * values[..., k, :] + w[1] * slopes[..., k, :]
                + w[2] * values[..., k1, :] + w[3] * slopes[..., k1, :])

    def _check(self, phase, coefficients) -> tuple[np.ndarray, np.ndarray]:
        phase = np.atleast_1d(np.asarray(phase, dtype=float))
        if phase.ndim != 1:
            raise ValueError(f"phase must be (T,), got shape {phase.shape}")
        a = np.asarray(coefficients, dtype=float)
        if a.shape not in ((self.n_components,), (phase.size, self.n_components)):
            raise ValueError(f"coefficients must be ({self.n_components},) or ({phase.size}, "
                             f"{self.n_components}), got shape {a.shape}")
        return phase, a

    def _evaluate(self, phase, coefficients, derivative: bool) -> np.ndarray:
        phase, a = self._check(phase, coefficients)
        if a.ndim == 1:  # one style for every frame: combine the samples first, then interpolate
            values = self.mean + np.tensordot(a, self.components, axes=1)
            slopes = self.mean_dphase + np.tensordot(a, self.components_dphase, axes=1)
            return self._interpolate(values, slopes, phase, derivative)
        out = self._interpolate(self.mean, self.mean_dphase, phase, derivative)
        comps = self._interpolate(self.components, self.components_dphase, phase, derivative)  # (m, T, ndof)
        return out + np.einsum("tm,mtd->td", a, comps)

    def theta(self, phase, coefficients) -> np.ndarray:
        """Joint angles Θ(μ, α) (Eq. 6): phase (T,) any real, coefficients (m,) or (T, m) → (T, ndof) rad."""
        return self._evaluate(phase, coefficients, derivative=False)

    def dtheta_dphase(self, phase, coefficients) -> np.ndarray:
        """∂Θ/∂μ = ∂Θ0/∂μ + Σ α_i ∂Θ_i/∂μ (Eq. 9): (T,), (m,) or (T, m) → (T, ndof) rad per unit phase."""
        return self._evaluate(phase, coefficients, derivative=True)

    def dtheta_dcoefficients(self, phase) -> np.ndarray:
        """∂Θ/∂α_i = Θ_i(μ) (Eq. 9): phase (T,) → (T, ndof, m)."""
        phase = np.atleast_1d(np.asarray(phase, dtype=float))
        comps = self._interpolate(self.components, self.components_dphase, phase, derivative=False)
        return np.moveaxis(comps, 0, -1)

    # --- joint angles, projection, activity -------------------------------------------------------

    def joint_angles(self, theta: np.ndarray, skeleton: Skeleton) -> np.ndarray:
        """Model angles (T, ndof) → full angle arrays (T, J, 3) in ``skeleton.orders``; other slots 0.

        Raises ValueError if a DOF's joint is missing from ``skeleton`` or has another Euler order than
        the training skeleton.
        """
        theta = np.asarray(theta, dtype=float)
        if theta.ndim != 2 or theta.shape[1] != self.n_dofs:
            raise ValueError(f"theta must be (T, {self.n_dofs}), got shape {theta.shape}")
        joints, slots = self.skeleton_slots(skeleton)
        out = np.zeros((theta.shape[0], skeleton.n_joints, 3))
        out[:, joints, slots] = theta
        return out

    def skeleton_slots(self, skeleton: Skeleton) -> tuple[np.ndarray, np.ndarray]:
        """(ndof,) joint indices and (ndof,) Euler slots of every DOF in ``skeleton``."""
        joints = np.empty(self.n_dofs, dtype=int)
        slots = np.empty(self.n_dofs, dtype=int)
        for d, (name, axis) in enumerate(zip(self.dof_joints, self.dof_axes, strict=True)):
            j = skeleton.index(name)
            order = skeleton.orders[j]
            if self.dof_orders and order != self.dof_orders[d]:
                raise ValueError(f"joint {name} has Euler order {order}, the model was built with "
                                 f"{self.dof_orders[d]}")
            joints[d], slots[d] = j, order.index(axis)
        return joints, slots

    def project(self, cycle: np.ndarray) -> np.ndarray:
        """Coefficients of a motion vector: cycle (N, ndof) radians → (m,) α_i = ⟨cycle − Θ0, Θ_i⟩."""
        cycle = np.asarray(cycle, dtype=float)
        if cycle.shape[-2:] != self.mean.shape:
            raise ValueError(f"cycle must be {self.mean.shape}, got shape {cycle.shape}")
        return np.tensordot(cycle - self.mean, self.components, axes=([-2, -1], [1, 2]))

    def reconstruct(self, coefficients: np.ndarray) -> np.ndarray:
        """Motion vector at the samples: (..., m) → (..., N, ndof) = Θ0 + Σ α_i Θ_i."""
        return self.mean + np.tensordot(np.asarray(coefficients, dtype=float), self.components, axes=1)

    def class_means(self) -> np.ndarray:
        """(n_activities, m) mean coefficients of each activity's training cycles."""
        act = np.array(self.cycle_activity)
        return np.stack([self.cycle_coefficients[act == a].mean(axis=0) for a in self.activities])

    def classify(self, coefficients: np.ndarray) -> np.ndarray:
        """Activity of each coefficient vector: (..., m) → (...,) strings.

        Linear discriminant analysis in α-space: the nearest activity mean in the Mahalanobis metric
        of the pooled within-activity covariance, shrunk halfway towards its diagonal so that an
        activity with few cycles stays well posed.
        """
        a = np.asarray(coefficients, dtype=float)
        if a.shape[-1] != self.n_components:
            raise ValueError(f"coefficients must end in {self.n_components}, got shape {a.shape}")
        labels = np.array(self.activities)
        if len(labels) == 1:
            return np.full(a.shape[:-1], labels[0])
        means = self.class_means()
        act = np.array(self.cycle_activity)
        centred = np.concatenate([self.cycle_coefficients[act == c] - means[i]
                                  for i, c in enumerate(self.activities)])
        cov = centred.T @ centred / max(len(centred) - len(labels), 1)
        cov = 0.5 * cov + 0.5 * np.diag(np.diag(cov)) + 1e-12 * np.eye(self.n_components)
        inv = np.linalg.inv(cov)
        diff = a[..., None, :] - means  # (..., C, m)
        dist = np.einsum("...ci,ij,...cj->...c", diff, inv, diff)
        return labels[np.argmin(dist, axis=-1)]


def dof_layout(joints: Sequence[str] = LOCOMOTION_JOINTS) -> tuple[tuple[str, ...], tuple[str, ...],
                                                                    tuple[str, ...]]:
    """DOF names, joints and world axes: every joint's X, Y, Z in that order."""
    names, js, axes = [], [], []
    for j in joints:
        for axis in "XYZ":
            names.append(f"{j}.{axis}")
            js.append(j)
            axes.append(axis)
    return tuple(names), tuple(js), tuple(axes)


def motion_vectors(cycles: Sequence[Cycle], dof_joints: Sequence[str], dof_axes: Sequence[str]) -> np.ndarray:
    """The model's DOFs of each cycle: (n, N, ndof) radians."""
    out = []
    for c in cycles:
        j = [c.joint_names.index(name) for name in dof_joints]
        s = [c.orders[jj].index(axis) for jj, axis in zip(j, dof_axes, strict=True)]
        out.append(c.angles[:, j, s])
    return np.stack(out)


def cyclic_derivative(samples: np.ndarray) -> np.ndarray:
    """Central finite differences on cyclic samples along axis −2: (..., N, D) → (..., N, D) per unit μ."""
    n = samples.shape[-2]
    return (np.roll(samples, -1, axis=-2) - np.roll(samples, 1, axis=-2)) * (n / 2.0)


def _ordered_activities(names: Sequence[str]) -> tuple[str, ...]:
    unique = set(names)
    return tuple([a for a in ACTIVITY_ORDER if a in unique] + sorted(unique - set(ACTIVITY_ORDER)))


def build_motion_model(cycles: Sequence[Cycle], *, sigma: float = 0.9,
                       dof_joints: Sequence[str] = LOCOMOTION_JOINTS,
                       n_components: int | None = None) -> MotionModel:
    """PCA of the cycles' motion vectors (module docstring; Eq. 5).

    cycles: at least two, all with the same sample count. sigma: fraction of the eigenvalue sum to keep,
    in (0, 1]; n_components: keep exactly this many instead.
    """
    if len(cycles) < 2:
        raise InputError(f"a motion model needs at least 2 gait cycles, found {len(cycles)}")
    if not 0.0 < sigma <= 1.0:
        raise InputError(f"sigma must be in (0, 1], found {sigma}")
    sizes = {c.samples for c in cycles}
    if len(sizes) != 1:
        raise ValueError(f"cycles have different sample counts {sorted(sizes)}")
    names, joints, axes = dof_layout(dof_joints)
    first = cycles[0]
    orders = tuple(first.orders[first.joint_names.index(j)] for j in joints)
    x = motion_vectors(cycles, joints, axes)  # (n, N, ndof)
    n, n_samples, ndof = x.shape
    mean = x.mean(axis=0)
    _, s, vt = np.linalg.svd((x - mean).reshape(n, -1), full_matrices=False)
    eigenvalues = s**2 / (n - 1)
    explained = np.cumsum(eigenvalues) / max(float(eigenvalues.sum()), 1e-300)
    m = int(n_components) if n_components is not None else int(np.searchsorted(explained, sigma - 1e-12) + 1)
    m = max(1, min(m, len(eigenvalues)))
    vt = vt[:m]
    big = np.argmax(np.abs(vt), axis=1)
    vt = vt * np.sign(vt[np.arange(m), big])[:, None]
    components = vt.reshape(m, n_samples, ndof)
    coefficients = np.tensordot(x - mean, components, axes=([1, 2], [1, 2]))
    return MotionModel(
        format_version=FORMAT_VERSION,
        dof_names=names, dof_joints=joints, dof_axes=axes,
        samples=n_samples,
        mean=mean, components=components,
        mean_dphase=cyclic_derivative(mean), components_dphase=cyclic_derivative(components),
        eigenvalues=eigenvalues,
        sigma=float(sigma),
        activities=_ordered_activities([c.activity for c in cycles]),
        cycle_coefficients=coefficients,
        cycle_activity=tuple(c.activity for c in cycles),
        cycle_subject=tuple(c.subject for c in cycles),
        cycle_clip=tuple(c.clip for c in cycles),
        cycle_duration_s=np.array([c.duration_s for c in cycles]),
        cycle_speed_mps=np.array([c.speed_mps for c in cycles]),
        cycle_leg_length_m=np.array([c.leg_length_m for c in cycles]),
        dof_orders=orders,
        cycle_label=tuple(c.label for c in cycles),
    )


_STRINGS = {"dof_names", "dof_joints", "dof_axes", "activities", "cycle_activity", "cycle_subject",
            "cycle_clip", "dof_orders", "cycle_label"}
_SCALARS = {"format_version": int, "samples": int, "sigma": float}


def save_motion_model(path: str | os.PathLike[str], model: MotionModel) -> None:
    """Write ``model`` to one ``.npz`` file, atomically (a temporary name beside it, then a rename)."""
    path = Path(path)
    arrays: dict[str, np.ndarray] = {"magic": np.array(_MAGIC)}
    for f in fields(model):
        value = getattr(model, f.name)
        arrays[f.name] = np.array(value, dtype=str) if f.name in _STRINGS else np.asarray(value)
    tmp = path.with_name(f".{path.name}.partial")
    try:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def load_motion_model(name_or_path: str | os.PathLike[str]) -> MotionModel:
    """Load a model: ``walk``, ``run`` or ``multi`` (the shipped models) or a path to a ``.npz`` file.

    Raises InputError, naming the file, when it is missing, not a Strider motion model, or of another
    format version.
    """
    path = resolve_model(str(name_or_path))
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except FileNotFoundError as e:
        raise InputError(f"{path}: no such motion model file") from e
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as e:
        raise InputError(f"{path}: not a Strider motion model (.npz): {e}") from e
    if "magic" not in arrays or str(arrays["magic"]) != _MAGIC:
        raise InputError(f"{path}: not a Strider motion model (no '{_MAGIC}' marker)")
    version = int(arrays.get("format_version", -1))
    if version != FORMAT_VERSION:
        raise InputError(f"{path}: motion model format version {version}, this Strider reads version "
                         f"{FORMAT_VERSION}; rebuild it with `strider model build`")
    kwargs = {}
    for f in fields(MotionModel):
        if f.name not in arrays:
            if f.name in ("dof_orders", "cycle_label"):
                continue
            raise InputError(f"{path}: motion model lacks the array {f.name!r}")
        value = arrays[f.name]
        if f.name in _STRINGS:
            kwargs[f.name] = tuple(str(v) for v in value.reshape(-1))
        elif f.name in _SCALARS:
            kwargs[f.name] = _SCALARS[f.name](value)
        else:
            kwargs[f.name] = np.asarray(value, dtype=float)
    model = MotionModel(**kwargs)
    n, d, m = model.samples, model.n_dofs, model.components.shape[0]
    if model.mean.shape != (n, d) or model.components.shape != (m, n, d) or \
            model.components_dphase.shape != (m, n, d) or model.cycle_coefficients.shape[1:] != (m,):
        raise InputError(f"{path}: motion model arrays have inconsistent shapes")
    return model
