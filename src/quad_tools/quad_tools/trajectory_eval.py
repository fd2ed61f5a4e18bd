"""``./quad eval BAG --pose-topic A (--reference-topic B | --reference-file F)``: an estimate
against a ground truth, with evo's APE and RPE.

The estimate is a pose topic of the bag; the ground truth another topic of it, or a file
(EuRoC ``vicon0`` or ground-truth CSV, TUM, plain CSV, or another bag's topic). Poses are read
by header stamp (:mod:`quad_core.pose_files`), sorted by it, then associated, aligned and
compared as ``evo_ape`` / ``evo_rpe`` do (:mod:`quad_tools.trajectory_metrics`). Written:
``report.json``, ``trajectory.csv`` (every associated pair with its errors) and
``plots/trajectory.png``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from quad_core import pose_files  # noqa: E402
from quad_core.pose_files import PoseCollector, PoseFileError, StampedPoses  # noqa: E402
from quad_tools import report  # noqa: E402
from quad_tools import trajectory_metrics as tm  # noqa: E402
from quad_tools.bag import NotABagError, Truncation  # noqa: E402
from quad_tools.bag.any_bag import (  # noqa: E402
    BagReadError,
    bag_name,
    cut_notes,
    cut_report,
    open_bag,
)


class TrajectoryEvalError(ValueError):
    """The estimate cannot be evaluated; the message names the bag, topic or file."""


@dataclass(frozen=True)
class PoseSource:
    """A bag topic (with its frames for tf), or a file (``format`` as pose_files reads it)."""

    topic: str = ''
    file: str = ''
    format: str = 'auto'
    frames: tuple[str, str] = ('', '')

    def describe(self) -> dict[str, Any]:
        where = {'topic': self.topic} if self.topic else {'file': self.file,
                                                           'format': self.format}
        if any(self.frames):
            where['frames'] = list(self.frames)
        return where


@dataclass
class TrajectoryEvaluation:
    """report.json's content, the comparison, and notes for stderr."""

    report: dict[str, Any]
    comparison: tm.Comparison
    notes: list[str] = field(default_factory=list)


def _series(poses: StampedPoses, name: str) -> tm.PoseSeries:
    """Sorted by stamp (a bag's order is its receive order)."""
    order = np.argsort(poses.t_ns, kind='stable')
    return tm.PoseSeries(poses.t[order], poses.position[order], poses.quaternion[order], name)


def read_poses(bag: str | Path, estimate: PoseSource, reference: PoseSource
               ) -> tuple[StampedPoses, StampedPoses, list[Truncation]]:
    """The estimate's and the reference's poses (topics read in one pass), and the cuts."""
    where = str(bag)
    try:
        with open_bag(bag) as opened:
            reader = opened.reader
            collectors = [PoseCollector(s.topic, pose_files.topic_type(reader, s.topic, where),
                                        *s.frames, where)
                          for s in (estimate, reference) if s.topic]
            topics = {c.topic for c in collectors}
            wanted = [c for c in reader.connections if c.topic in topics]
            for connection, _, data in reader.messages(connections=wanted):
                msg = pose_files.deserialize(reader, data, connection.msgtype)
                for collector in collectors:
                    if collector.topic == connection.topic:
                        collector.add(msg)
            got = [c.result() for c in collectors]
            cuts = opened.cuts
        est = got[0]
        ref = got[1] if reference.topic else pose_files.read(reference.file, reference.format)
    except (NotABagError, BagReadError, PoseFileError, OSError) as exc:
        raise TrajectoryEvalError(str(exc)) from exc
    for source, poses in ((estimate, est), (reference, ref)):
        if len(poses) < 2:
            what = source.topic or source.file
            raise TrajectoryEvalError(f'{bag}: {what}: {len(poses)} poses; at least 2 needed')
        try:
            poses.check()
        except PoseFileError as exc:
            raise TrajectoryEvalError(str(exc)) from exc
    return est, ref, cuts


def _span(poses: StampedPoses) -> dict[str, Any]:
    return {'poses': len(poses), 'start_s': float(poses.t[0]), 'end_s': float(poses.t[-1])}


def build_report(name: str, estimate: PoseSource, reference: PoseSource,
                 est: StampedPoses, ref: StampedPoses, settings: tm.Settings,
                 c: tm.Comparison) -> dict[str, Any]:
    """report.json of a trajectory evaluation."""
    s = settings
    return {
        'report': 'trajectory', 'bag': name,
        'estimate': {**estimate.describe(), **_span(est)},
        'reference': {**reference.describe(), **_span(ref)},
        'association': {'max_diff_s': s.max_diff_s, 'offset_s': s.offset_s,
                        'pairs': len(c.ape_translation_m),
                        'duration_s': float(c.reference.t[-1] - c.reference.t[0])},
        'alignment': c.alignment.as_dict(),
        'ape': {'translation_m': tm.statistics(c.ape_translation_m),
                'rotation_rad': tm.statistics(c.ape_rotation_rad)},
        'rpe': {'delta': s.delta, 'delta_unit': s.delta_unit, 'all_pairs': s.all_pairs,
                'pairs': len(c.rpe_pairs),
                'translation_m': tm.statistics(c.rpe_translation_m),
                'rotation_rad': tm.statistics(c.rpe_rotation_rad)},
    }


def evaluate_trajectory(bag: str | Path, estimate: PoseSource, reference: PoseSource,
                        settings: tm.Settings) -> TrajectoryEvaluation:
    """Read, associate, align and compare; raises TrajectoryEvalError on bad input."""
    est, ref, cuts = read_poses(bag, estimate, reference)
    try:
        comparison = tm.compare(_series(ref, reference.topic or reference.file),
                                _series(est, estimate.topic), settings)
    except tm.TrajectoryError as exc:
        raise TrajectoryEvalError(f'{bag}: {exc}') from exc
    result = build_report(bag_name(bag), estimate, reference, est, ref, settings, comparison)
    if cuts:
        result['truncated'] = cut_report(cuts)
    notes = cut_notes(cuts)
    unmatched = len(est) - len(comparison.estimate)
    if unmatched:
        notes.append(f'note: {unmatched} of {len(est)} estimated poses have no reference pose '
                     f'within {settings.max_diff_s:g} s and are not evaluated')
    return TrajectoryEvaluation(result, comparison, notes)


CSV_COLUMNS = ('t,x_ref,y_ref,z_ref,x_est,y_est,z_est,ape_translation_m,ape_rotation_rad')


def write_evaluation(ev: TrajectoryEvaluation, out: Path) -> None:
    """report.json, trajectory.csv and plots/trajectory.png in ``out``."""
    c = ev.comparison
    out.mkdir(parents=True, exist_ok=True)
    report.write_report(ev.report, out / 'report.json')
    table = np.column_stack([c.reference.t - c.reference.t[0], c.reference.position,
                             c.estimate.position, c.ape_translation_m, c.ape_rotation_rad])
    np.savetxt(out / 'trajectory.csv', table, delimiter=',', header=CSV_COLUMNS, comments='',
               fmt='%.9g')
    (out / 'plots').mkdir(exist_ok=True)
    plot(ev, out / 'plots' / 'trajectory.png')


def plot(ev: TrajectoryEvaluation, path: Path) -> None:
    """The paths from above, and the APE and RPE (translation) over time."""
    c, r = ev.comparison, ev.report
    t = c.reference.t - c.reference.t[0]
    fig, (top, ape, rpe) = plt.subplots(3, 1, figsize=(9, 10),
                                        gridspec_kw={'height_ratios': [2, 1, 1]})
    top.plot(*c.reference.position[:, :2].T, 'k--', lw=1.2, label='reference')
    top.plot(*c.estimate.position[:, :2].T, 'C0', lw=1.0,
             label=f'estimate ({r["alignment"]["method"]} aligned)')
    top.set_xlabel('x (m)')
    top.set_ylabel('y (m)')
    top.set_aspect('equal', adjustable='datalim')
    top.legend(loc='best')
    stats = r['ape']['translation_m']
    ape.plot(t, c.ape_translation_m, 'C3', lw=1.0)
    ape.set_ylabel('APE (m)')
    ape.set_title(f'APE translation: RMSE {stats["rmse"]:.4g} m, max {stats["max"]:.4g} m')
    j = c.rpe_pairs[:, 1]
    rpe.plot(t[j], c.rpe_translation_m, 'C2', lw=1.0)
    rpe.set_ylabel('RPE (m)')
    rpe.set_xlabel('t (s)')
    rpe.set_title(f'RPE translation per {r["rpe"]["delta"]:g} {r["rpe"]["delta_unit"]}: RMSE '
                  f'{r["rpe"]["translation_m"]["rmse"]:.4g} m')
    fig.suptitle(f'{r["bag"]}: {r["estimate"].get("topic")} against '
                 f'{r["reference"].get("topic") or Path(r["reference"]["file"]).name}')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def headline(r: dict[str, Any]) -> str:
    """The lines printed after an evaluation."""
    ape, rpe = r['ape'], r['rpe']
    return (f"{r['bag']}: {r['association']['pairs']} pose pairs, alignment "
            f"{r['alignment']['method']}\n"
            f"APE translation RMSE {ape['translation_m']['rmse']:.4g} m (max "
            f"{ape['translation_m']['max']:.4g} m), rotation RMSE "
            f"{ape['rotation_rad']['rmse']:.4g} rad\n"
            f"RPE per {rpe['delta']:g} {rpe['delta_unit']}: translation RMSE "
            f"{rpe['translation_m']['rmse']:.4g} m, rotation RMSE "
            f"{rpe['rotation_rad']['rmse']:.4g} rad")
