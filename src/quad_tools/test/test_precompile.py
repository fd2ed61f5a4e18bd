"""precompile --fresh: every cached kernel of a module goes, wherever numba keeps it."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numba
import pytest

from quad_tools.precompile import forget

KERNELS = '''
from numba import njit


@njit(cache=True)
def twice(x):
    return 2.0 * x
'''


def _cached_module(tmp_path: Path, name: str):
    """A module with one cached kernel, compiled once (so numba has written it to disk)."""
    source = tmp_path / f'{name}.py'
    source.write_text(KERNELS)
    spec = importlib.util.spec_from_file_location(name, source)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.twice(1.5) == 3.0
    return module


@pytest.mark.parametrize('cache_dir', [False, True], ids=['beside the source', 'NUMBA_CACHE_DIR'])
def test_forget_removes_the_cached_kernels_of_a_module_and_no_other(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, cache_dir: bool) -> None:
    monkeypatch.setattr(numba.config, 'CACHE_DIR', str(tmp_path / 'cache') if cache_dir else '')
    edited, other = (_cached_module(tmp_path, f'kernels_{k}_{cache_dir:d}') for k in 'ab')
    root = tmp_path / 'cache' if cache_dir else tmp_path / '__pycache__'
    before = {p.name for p in root.rglob('*.nb[ic]')}
    assert {n.split('.')[0] for n in before} == {edited.__name__, other.__name__}
    assert forget([edited]) == 2  # the index and the compiled data of `twice`
    assert {p.name for p in root.rglob('*.nb[ic]')} == {
        n for n in before if n.startswith(other.__name__)}
