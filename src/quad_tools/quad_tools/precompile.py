"""``python -m quad_tools.precompile``: fill numba's on-disk cache with every kernel the nodes,
the headless runner and the benches use, for the types they use, so that no node compiles
anything when it starts (``./quad setup`` and the Docker image run it).

It does not list kernels or signatures: it runs the real code paths briefly, so whatever they
call is compiled (or, when already cached, loaded):

- for every scenario in ``config/scenarios`` and every controller preset in
  ``config/controllers`` (each on the first scenario that can fly it): the simulator's plant and
  sensors as ``sim_node`` steps them, the onboard stack as ``smc_node`` feeds it (on the
  estimator and on ground truth), and the headless runner on one vehicle (recorded, and in its
  compiled loop) and on a batch large
  enough for the parallel kernels (Monte Carlo, the campaign, the benches), with the sensor
  rows of a Monte Carlo rerun;
- the bridge's Vicon UDP path (the simulator's emitter, the receiver, the conditioner) and a
  Nexus file read for replay.

It ends with ``numba: N kernels compiled, M loaded from the cache``; a second run compiles 0.
``--fresh`` first removes every cached kernel of the suite (``./quad`` passes it when a kernel
file changed): numba checks a cached kernel against its own file alone, so one that calls or
inlines a kernel of another file would keep that kernel's old code.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
import types
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from numba.core.caching import CacheImpl
from numba.core.registry import CPUDispatcher

from quad_core import config
from quad_core.nodes import jit_summary
from quad_core.vicon_stream import encode, object_of
from quad_mocap_bridge import sources
from quad_mocap_bridge.conditioning import PoseConditioner
from quad_mocap_bridge.vicon_receiver import UdpConfig, ViconReceiver
from quad_sim import plant, sim_node
from quad_smc import controller, smc_node
from quad_tools.runner import prepare, simulate
from quad_tools.scenario import Scenario, load_scenario

#: Control steps each scenario is flown for: enough to pass through every stage once.
STEPS = 3
#: A batch large enough for the parallel (prange) builds of the plant and the controllers.
BATCH = max(plant.PARALLEL_FROM, controller.PARALLEL_FROM)


def scenarios() -> Iterator[tuple[str, Scenario]]:
    """Every scenario file, then every controller preset no scenario file uses, each on the
    first scenario whose airframe it can fly; all shortened to STEPS control steps."""
    files = sorted((config.config_root() / 'scenarios').glob('*.yaml'))
    loaded = [load_scenario(path)[0] for path in files]
    flown = {sc.controller for sc in loaded}
    presets = sorted(p.stem for p in (config.config_root() / 'controllers').glob('*.yaml'))
    for path, sc in zip(files, loaded):
        yield path.stem, _short(sc)
    for preset in (p for p in presets if p not in flown):
        yield from _first_that_flies(preset, loaded)


def _short(sc: Scenario, **changes: object) -> Scenario:
    return dataclasses.replace(sc, duration_s=STEPS / sc.control_rate_hz, settle_s=0.0,
                               **changes)


def _first_that_flies(preset: str, loaded: list[Scenario]) -> Iterator[tuple[str, Scenario]]:
    for sc in loaded:
        candidate = _short(sc, controller=preset)
        try:
            prepare(candidate)
        except (ValueError, ImportError):  # a preset for another airframe, or a missing extra
            continue
        yield f'{preset} (on {sc.airframe})', candidate
        return
    print(f'precompile: no scenario flies the controller preset {preset}', file=sys.stderr)


def fly(sc: Scenario) -> None:
    """The node suite's and the runner's code paths on one scenario."""
    sim_node.rehearse(sc)
    smc_node.rehearse(sc)
    setup = prepare(sc)
    truth = sc.true_params.apply(setup.nominal)
    simulate(setup, [truth], record=True)
    simulate(setup, [truth])
    simulate(setup, [truth] * BATCH)
    simulate(setup, [truth], record=True, sensor_rows=(np.array([BATCH - 1]), BATCH))


def bridge() -> None:
    """The Vicon UDP path, emitter to conditioner, and a Nexus file read for replay."""
    receiver, conditioner = ViconReceiver(UdpConfig(stamp='frame'), {'quad'}), PoseConditioner()
    for frame in range(1, STEPS + 1):
        obj = object_of('quad', np.array([0.1 * frame, 0.0, 1.0]), np.array([1.0, 0, 0, 0]))
        got = receiver.receive(encode(frame, [obj]), '127.0.0.1', frame * 10_000_000)
        assert got.poses, got  # the body is configured: its pose is parsed, as in the node
        for pose in got.poses:
            conditioner.condition(got.stamp_ns * 1e-9, pose.position, pose.quaternion,
                                  frame * 0.01)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / 'nexus.csv'
        rows = ['Segments', '100', ',,quad:quad,,,,,', 'Frame,Sub Frame,RX,RY,RZ,TX,TY,TZ',
                ',,deg,deg,deg,mm,mm,mm']
        path.write_text('\n'.join(rows + [f'{k},0,0,0,{k},{k},0,1000' for k in range(1, 4)])
                        + '\n')
        sources.read(path)


def forget(modules: list[types.ModuleType]) -> int:
    """Remove numba's cached kernels of these modules, wherever numba keeps them (beside the
    source or under ``NUMBA_CACHE_DIR``); how many cache files went."""
    removed = 0
    for module in modules:
        source = module.__file__
        # numba's own choice of place, in its order (a private list of the pinned numba).
        place = next(found.get_cache_path() for locator in CacheImpl._locator_classes
                     if (found := locator.from_function(forget, source)) is not None)
        for cached in Path(place).glob(f'{Path(source).stem}.*.nb[ic]'):
            cached.unlink()
            removed += 1
    return removed


def suite_modules() -> list[types.ModuleType]:
    """The suite's modules imported so far that hold or call kernels (this module imports
    every one); a kernel built at run time lives in a module that imports others."""
    return [m for name, m in sorted(sys.modules.items())
            if name.split('.')[0].startswith('quad_') and getattr(m, '__file__', None)
            and any(isinstance(v, CPUDispatcher) for v in vars(m).values())]


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--fresh', action='store_true',
                        help="first remove every cached kernel of the suite's modules")
    args = parser.parse_args(argv)
    start = time.monotonic()
    if args.fresh:
        print(f'precompile: {forget(suite_modules())} cached files removed', file=sys.stderr)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')  # gain-check warnings of presets on other scenarios
        for name, sc in scenarios():
            fly(sc)
            print(f'precompile: {name} ({time.monotonic() - start:.0f} s)', file=sys.stderr,
                  flush=True)
        bridge()
    print(f'precompile: done in {time.monotonic() - start:.0f} s ({jit_summary()})', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
