"""When and with which stamp each frame of a recording is replayed (pure: no ROS).

Frames go out at their recorded spacing divided by ``rate_factor`` (0: as fast as possible),
once or looped. Stamps: a file's capture time as it is; a receive time less ``latency_s``;
seconds from the start of a take added to the moment the replay started. Each loop adds one
recording span (last − first frame, plus one median frame period) to the stamps, so they keep
increasing and the conditioner's order check still holds.

Bodies: a file whose one body is not the bridge's ``body`` (EuRoC's ``vicon0``, another
subject name) is replayed as ``body``, and the bridge says so at start; a file of several bodies
none of which is ``body`` is refused, naming both, since which one is meant cannot be guessed.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from quad_core.config import spec
from quad_core.mocap_frames import UP_AXES
from quad_mocap_bridge.sources import FORMATS, NEXUS_ROTATIONS, Frame, Recording


@dataclass(frozen=True)
class ReplayConfig:
    """The ``replay.*`` parameters of the bridge."""

    #: The file (or bag folder) to replay.
    path: str = spec('')
    format: str = spec('auto', choices=('auto', *FORMATS))
    #: Recorded speed × this; 0: as fast as possible.
    rate_factor: float = spec(1.0, low=0.0, high=1000.0)
    loop: bool = spec(False)
    #: The source's vertical axis; empty: the format's own (Motive y, the others z).
    up: str = spec('', choices=('', *UP_AXES))
    nexus_rotation: str = spec('helical', choices=NEXUS_ROTATIONS)
    #: The body name of a EuRoC file (it names none).
    euroc_body: str = spec('vicon0')
    #: A bag's PoseStamped topics to replay; empty: its /vrpn_mocap/<body>/pose topics (or
    #: every PoseStamped topic if it has none).
    topics: tuple[str, ...] = spec(())
    #: Start once each replayed body's pose topic (and the configured body's) has this many
    #: subscribers (best-effort poses sent before a subscriber matched are lost to it).
    wait_subscribers: int = spec(0, low=0, high=100)
    #: Then wait this long more (discovery finishes on the subscriber's side a little later).
    start_delay_s: float = spec(0.0, low=0.0, high=60.0, unit='s')


@dataclass(frozen=True)
class Scheduled:
    """One frame to publish."""

    #: Seconds after the replay's start at which it is due (0 for all when as fast as possible).
    due_s: float
    #: The stamp of its poses, ns.
    stamp_ns: int
    frame: Frame
    loop: int


def map_body(recording: Recording, body: str) -> tuple[Recording, str | None]:
    """The recording with its one body renamed ``body`` when it names another, and the note
    saying so (None when nothing was renamed). ValueError for several bodies, none ``body``."""
    bodies = recording.bodies
    if not bodies or body in bodies:
        return recording, None
    if len(bodies) > 1:
        raise ValueError(f'{recording.path}: the file has the bodies {", ".join(bodies)}, not '
                         f'the bridge\'s body {body}; set body to the one to replay')
    frames = tuple(dataclasses.replace(f, poses=tuple(dataclasses.replace(p, body=body)
                                                      for p in f.poses))
                   for f in recording.frames)
    gaps = tuple(dataclasses.replace(g, body=body) for g in recording.gaps)
    note = (f'{recording.path} names its body {bodies[0]}; replayed as the bridge\'s body '
            f'{body}')
    return dataclasses.replace(recording, frames=frames, gaps=gaps), note


def span_ns(recording: Recording) -> int:
    """The stamp offset of one loop: the recording's span plus one median frame period."""
    times = np.array([f.t_ns for f in recording.frames], dtype=np.int64)
    if len(times) < 2:
        return 1
    return int(times[-1] - times[0] + max(int(np.median(np.diff(times))), 1))


def schedule(recording: Recording, rate_factor: float, loop: bool, start_ns: int,
             latency_s: float) -> Iterator[Scheduled]:
    """Every frame with its due time and stamp; endless when ``loop``."""
    if not recording.frames:
        return
    first, span = recording.frames[0].t_ns, span_ns(recording)
    offset = {'capture': 0, 'receive': -round(latency_s * 1e9),
              'relative': start_ns - first}[recording.time_kind]
    k = 0
    while True:
        for frame in recording.frames:
            elapsed = frame.t_ns - first + k * span
            due = elapsed * 1e-9 / rate_factor if rate_factor > 0 else 0.0
            yield Scheduled(due, frame.t_ns + offset + k * span, frame, k)
        if not loop:
            return
        k += 1
