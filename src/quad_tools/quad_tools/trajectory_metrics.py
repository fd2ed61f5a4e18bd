"""Trajectory error metrics as evo defines them, in plain batched numpy (no ROS, no evo).

An estimate is compared with a reference, both stamped pose series:

- **association** (evo's ``associate_trajectories``, nearest time): each pose of the shorter
  series is paired with the pose of the longer one nearest in time, when they are at most
  ``max_diff_s`` apart; ``offset_s`` is added to the estimate's stamps first;
- **alignment** of the estimate onto the reference by Umeyama's method: ``none``, ``se3``
  (rotation and translation) or ``sim3`` (and scale);
- **APE**, the absolute pose error per pair: the translation error |p_est − p_ref| and the
  rotation angle of R_est⁻¹ R_ref;
- **RPE** over a delta (in frames or in metres travelled along the estimate): for pose pairs
  (i, j), E = (Q_i⁻¹ Q_j)⁻¹ (P_i⁻¹ P_j) with Q the reference and P the estimate; its
  translation norm and rotation angle.

Statistics per error: ``rmse``, ``mean``, ``median``, ``std`` (population), ``min``,
``max``, ``sse``, as evo prints them. Stamps are float seconds (``sec + nanosec · 1e-9``, as
evo reads them) and must be increasing.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

ALIGNMENTS = ('none', 'se3', 'sim3')
DELTA_UNITS = ('frames', 'meters')


class TrajectoryError(ValueError):
    """The series cannot be compared (no common stamps, a degenerate alignment, ...)."""


@dataclass(frozen=True)
class PoseSeries:
    """Stamped poses: t (N,) s increasing, position (N, 3) m, unit quaternion (N, 4) w x y z."""

    t: np.ndarray
    position: np.ndarray
    quaternion: np.ndarray
    name: str = ''

    def __post_init__(self) -> None:
        n = len(self.t)
        if self.position.shape != (n, 3) or self.quaternion.shape != (n, 4):
            raise ValueError(f'{self.name}: {n} stamps, positions {self.position.shape}, '
                             f'quaternions {self.quaternion.shape}')

    def __len__(self) -> int:
        return len(self.t)

    def take(self, index: np.ndarray) -> PoseSeries:
        """The poses at ``index``."""
        return PoseSeries(self.t[index], self.position[index], self.quaternion[index],
                          self.name)


# --- rotations -----------------------------------------------------------------------------------

def rotation_matrices(q: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices of (N, 4) quaternions (w, x, y, z), normalized first."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], axis=1)


def rotation_angle(r: np.ndarray) -> np.ndarray:
    """(N,) angle of (N, 3, 3) rotations, rad in [0, π]: atan2(|axis|·sin, cos), accurate near
    0 and π, unlike the arccos of the trace."""
    axis = np.stack([r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0],
                     r[:, 1, 0] - r[:, 0, 1]], axis=-1)
    cos = (np.trace(r, axis1=1, axis2=2) - 1.0) / 2.0
    return np.arctan2(np.linalg.norm(axis, axis=1) / 2.0, cos)


def _transpose(r: np.ndarray) -> np.ndarray:
    return np.swapaxes(r, -1, -2)


# --- association ---------------------------------------------------------------------------------

def matching_indices(stamps_1: np.ndarray, stamps_2: np.ndarray, max_diff: float,
                     offset_2: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """For each stamp of ``stamps_1``, the nearest of ``stamps_2 + offset_2`` if within
    ``max_diff``: (indices into 1, indices into 2). ``stamps_2`` must be sorted.

    A tie goes to the earlier stamp, as evo's binary search has it.
    """
    s2 = np.asarray(stamps_2, dtype=float) + offset_2
    s1 = np.asarray(stamps_1, dtype=float)
    if len(s2) == 0 or len(s1) == 0:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    upper = np.minimum(np.searchsorted(s2, s1, side='right'), len(s2) - 1)
    diff_ub = s2[upper] - s1
    diff_lb = np.where(upper > 0, s1 - s2[np.maximum(upper - 1, 0)], np.inf)
    inside = (s1 >= s2[0] - max_diff) & (s1 <= s2[-1] + max_diff)
    take_upper = (diff_ub <= max_diff) & (diff_ub < diff_lb)
    take_lower = ~take_upper & (diff_lb <= max_diff) & (diff_lb <= diff_ub)
    keep = inside & (take_upper | take_lower)
    index_2 = np.where(take_upper, upper, upper - 1)
    return np.flatnonzero(keep), index_2[keep]


def associate(reference: PoseSeries, estimate: PoseSeries, max_diff_s: float,
              offset_s: float = 0.0) -> tuple[PoseSeries, PoseSeries]:
    """The matched pairs (reference, estimate), starting from the series with fewer poses so
    that none of its poses is lost; ``offset_s`` is added to the estimate's stamps."""
    if not (np.all(np.diff(reference.t) >= 0) and np.all(np.diff(estimate.t) >= 0)):
        raise TrajectoryError('stamps must be increasing')
    if len(estimate) > len(reference):
        i_ref, i_est = matching_indices(reference.t, estimate.t, max_diff_s, offset_s)
    else:
        i_est, i_ref = matching_indices(estimate.t, reference.t, max_diff_s, -offset_s)
    if len(i_ref) == 0:
        raise TrajectoryError(
            f'no matching stamps between {reference.name or "the reference"} '
            f'({_span(reference)}) and {estimate.name or "the estimate"} ({_span(estimate)}) '
            f'within {max_diff_s:g} s, offset {offset_s:g} s')
    return reference.take(i_ref), estimate.take(i_est)


def _span(s: PoseSeries) -> str:
    return f'{len(s)} poses, {s.t[0]:.3f} to {s.t[-1]:.3f} s' if len(s) else 'no poses'


# --- alignment -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Alignment:
    """p_aligned = scale · rotation · p + translation; R_aligned = rotation · R."""

    method: str
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    scale: float = 1.0

    def apply(self, s: PoseSeries) -> PoseSeries:
        q_align = _quat_from_matrix(self.rotation)
        position = self.scale * s.position @ self.rotation.T + self.translation
        return PoseSeries(s.t, position, _quat_multiply(q_align, s.quaternion), s.name)

    def as_dict(self) -> dict[str, Any]:
        return {'method': self.method, 'rotation': self.rotation.tolist(),
                'translation_m': self.translation.tolist(), 'scale': self.scale,
                'rotation_angle_rad': float(rotation_angle(self.rotation[None])[0])}


def umeyama(x: np.ndarray, y: np.ndarray, with_scale: bool) -> tuple[np.ndarray, np.ndarray,
                                                                      float]:
    """(R, t, c) minimizing Σ |y_i − (c R x_i + t)|² for (N, 3) points (Umeyama 1991)."""
    n = len(x)
    mean_x, mean_y = x.mean(axis=0), y.mean(axis=0)
    dx, dy = x - mean_x, y - mean_y
    sigma_x = np.sum(dx * dx) / n                      # eq. (36)
    cov = dy.T @ dx / n                                # eq. (38)
    u, d, vt = np.linalg.svd(cov)
    if np.count_nonzero(d > np.finfo(d.dtype).eps) < 2:
        raise TrajectoryError(f'degenerate alignment: the {n} matched positions do not span '
                              'a plane (too few, or all on a line)')
    s = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0.0:     # a proper rotation (eq. 43)
        s[2, 2] = -1.0
    r = u @ s @ vt                                     # eq. (40)
    c = float(np.trace(np.diag(d) @ s) / sigma_x) if with_scale else 1.0   # eq. (42)
    return r, mean_y - c * r @ mean_x, c               # eq. (41)


def align(reference: PoseSeries, estimate: PoseSeries, method: str) -> Alignment:
    """The alignment of the (associated) estimate onto the reference."""
    if method not in ALIGNMENTS:
        raise ValueError(f'alignment must be one of {", ".join(ALIGNMENTS)}, got {method!r}')
    if method == 'none':
        return Alignment('none')
    r, t, c = umeyama(estimate.position, reference.position, method == 'sim3')
    return Alignment(method, r, t, c)


def _quat_from_matrix(m: np.ndarray) -> np.ndarray:
    """The unit quaternion (w, x, y, z) of one rotation matrix, from the largest of 1 + trace
    and the diagonal (Shepperd's method), so that no division is by a small number."""
    trace = np.trace(m)
    if trace > max(m[0, 0], m[1, 1], m[2, 2]):
        r = np.sqrt(1.0 + trace)
        q = np.array([r / 2, (m[2, 1] - m[1, 2]) / (2 * r), (m[0, 2] - m[2, 0]) / (2 * r),
                      (m[1, 0] - m[0, 1]) / (2 * r)])
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        r = np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        q = np.zeros(4)
        q[0], q[1 + i] = (m[k, j] - m[j, k]) / (2 * r), r / 2
        q[1 + j], q[1 + k] = (m[j, i] + m[i, j]) / (2 * r), (m[k, i] + m[i, k]) / (2 * r)
    return q / np.linalg.norm(q)


def _quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a ⊗ b for one quaternion ``a`` and (N, 4) ``b``."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b.T
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=-1)


# --- errors --------------------------------------------------------------------------------------

def statistics(error: np.ndarray) -> dict[str, float]:
    """evo's statistics of an error array."""
    e = np.asarray(error, dtype=float)
    return {'rmse': float(np.sqrt(np.mean(e * e))), 'mean': float(np.mean(e)),
            'median': float(np.median(e)), 'std': float(np.std(e)), 'min': float(np.min(e)),
            'max': float(np.max(e)), 'sse': float(np.sum(e * e))}


def ape(reference: PoseSeries, estimate: PoseSeries) -> tuple[np.ndarray, np.ndarray]:
    """(translation error m, rotation angle rad) per associated pair."""
    translation = np.linalg.norm(estimate.position - reference.position, axis=1)
    r_est, r_ref = rotation_matrices(estimate.quaternion), rotation_matrices(reference.quaternion)
    return translation, rotation_angle(_transpose(r_est) @ r_ref)


def pairs_by_index(n: int, delta: int, all_pairs: bool) -> np.ndarray:
    """(M, 2) index pairs ``delta`` frames apart: consecutive (0, δ), (δ, 2δ), ... or every
    (i, i + δ)."""
    first = np.arange(0, n - delta) if all_pairs else np.arange(0, n, delta)[:-1]
    first = first[first + delta < n]
    return np.column_stack([first, first + delta]).astype(int)


def pairs_by_path(position: np.ndarray, delta_m: float, tolerance_m: float,
                  all_pairs: bool) -> np.ndarray:
    """(M, 2) index pairs ``delta_m`` of travelled path apart.

    Consecutive: from pose 0, the next pose once the path since the last one reaches delta.
    All pairs: for each i, the later pose whose path from i is nearest to delta, if within
    ``tolerance_m``.
    """
    steps = np.linalg.norm(np.diff(position, axis=0), axis=1)
    if not all_pairs:
        ids, since = [0], 0.0
        for i, step in enumerate(steps, start=1):
            since += float(step)
            if since >= delta_m:
                ids.append(i)
                since = 0.0
        return np.column_stack([ids[:-1], ids[1:]]).astype(int).reshape(-1, 2)
    travelled = np.concatenate([[0.0], np.cumsum(steps)])
    n = len(travelled)
    i = np.arange(n - 1)
    # The path from i is non-decreasing in j, so the nearest to delta is next to where
    # delta would be inserted; the neighbours either side cover rounding in that search.
    at = np.searchsorted(travelled, travelled[i] + delta_m, side='left')
    candidates = np.clip(at[:, None] + np.array([-1, 0, 1]), (i + 1)[:, None], n - 1)
    miss = np.abs((travelled[candidates] - travelled[i, None]) - delta_m)
    best = candidates[i, np.argmin(miss, axis=1)]   # a tie goes to the earlier pose
    # equal path lengths (the vehicle at rest): the first pose with that length
    best = np.maximum(np.searchsorted(travelled, travelled[best], side='left'), i + 1)
    keep = np.abs((travelled[best] - travelled[i]) - delta_m) <= tolerance_m
    return np.column_stack([i[keep], best[keep]]).astype(int).reshape(-1, 2)


def rpe(reference: PoseSeries, estimate: PoseSeries, pairs: np.ndarray
        ) -> tuple[np.ndarray, np.ndarray]:
    """(translation error m, rotation angle rad) of each pose pair (i, j)."""
    if len(pairs) == 0:
        raise TrajectoryError('the RPE delta gives no pose pairs; make it smaller')
    i, j = pairs[:, 0], pairs[:, 1]
    rq, rp = rotation_matrices(reference.quaternion), rotation_matrices(estimate.quaternion)
    rqi_t, rpi_t = _transpose(rq[i]), _transpose(rp[i])
    tq = np.einsum('nab,nb->na', rqi_t, reference.position[j] - reference.position[i])
    tp = np.einsum('nab,nb->na', rpi_t, estimate.position[j] - estimate.position[i])
    r_q, r_p = rqi_t @ rq[j], rpi_t @ rp[j]
    # E = Q_rel⁻¹ P_rel: rotation R_q^T R_p, translation R_q^T (t_p − t_q)
    return np.linalg.norm(tp - tq, axis=1), rotation_angle(_transpose(r_q) @ r_p)


# --- all of it -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Settings:
    """How two series are compared (evo's defaults)."""

    max_diff_s: float = 0.01
    offset_s: float = 0.0
    alignment: str = 'none'
    delta: float = 1.0
    delta_unit: str = 'frames'
    all_pairs: bool = False
    #: Relative tolerance on a metres delta in all-pairs mode.
    delta_tolerance: float = 0.1

    def __post_init__(self) -> None:
        if self.alignment not in ALIGNMENTS:
            raise ValueError(f'align: one of {", ".join(ALIGNMENTS)}, '
                             f'got {self.alignment!r}')
        if self.delta_unit not in DELTA_UNITS:
            raise ValueError(f'delta-unit: one of {", ".join(DELTA_UNITS)}, '
                             f'got {self.delta_unit!r}')
        if not (self.max_diff_s >= 0 and np.isfinite(self.max_diff_s)):
            raise ValueError(f'max-diff: must be >= 0 s, got {self.max_diff_s!r}')
        if not np.isfinite(self.offset_s):
            raise ValueError(f'offset: must be finite, got {self.offset_s!r}')
        if not (self.delta > 0 and np.isfinite(self.delta)) or (
                self.delta_unit == 'frames' and self.delta != int(self.delta)):
            raise ValueError(f'delta: must be a positive number (an integer of frames), '
                             f'got {self.delta!r}')


@dataclass(frozen=True)
class Comparison:
    """The associated, aligned series and every error."""

    reference: PoseSeries
    estimate: PoseSeries
    alignment: Alignment
    ape_translation_m: np.ndarray
    ape_rotation_rad: np.ndarray
    rpe_pairs: np.ndarray
    rpe_translation_m: np.ndarray
    rpe_rotation_rad: np.ndarray


def compare(reference: PoseSeries, estimate: PoseSeries, settings: Settings = Settings()
            ) -> Comparison:
    """Associate, align, then APE and RPE, as ``evo_ape`` and ``evo_rpe`` do."""
    ref, est = associate(reference, estimate, settings.max_diff_s, settings.offset_s)
    alignment = align(ref, est, settings.alignment)
    est = alignment.apply(est)
    ape_t, ape_r = ape(ref, est)
    if settings.delta_unit == 'frames':
        pairs = pairs_by_index(len(est), int(settings.delta), settings.all_pairs)
    else:
        pairs = pairs_by_path(est.position, settings.delta,
                              settings.delta * settings.delta_tolerance, settings.all_pairs)
    rpe_t, rpe_r = rpe(ref, est, pairs)
    return Comparison(ref, est, alignment, ape_t, ape_r, pairs, rpe_t, rpe_r)
