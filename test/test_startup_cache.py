"""The Numba cache of asagao_ros.core never runs code compiled from older sources.

Numba keys its on-disk cache on each kernel's own file, so a kernel whose callee in another
file was edited would load its old machine code. ``asagao_ros.core._drop_stale_numba_cache``
stamps every cache folder with a digest of the package's sources. These tests run the real
``asagao_ros/core/__init__.py`` (copied verbatim) as the ``__init__`` of a tiny package of
two cached kernels, ``b.outer`` calling ``a.inner``, in fresh interpreters: after an edit to
``a.py`` alone, ``b.outer`` must return the new value, with the cache in-tree and under a
``NUMBA_CACHE_DIR``, and with both files in the package folder or in two subfolders (as
the core's rooms are: ``scene/a.py`` called from ``dynamics/b.py``).
"""
import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

# Subprocesses, whole fades or sweeps: out of `make test-fast`.
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
CORE_INIT = REPO / 'asagao_ros' / 'core' / '__init__.py'
RUN_TIMEOUT_S = 120.0

A_PY = '''import numba


@numba.njit(cache=True)
def inner(x):
    return x + {value}
'''

B_PY = '''import numba

from {dots}a import inner


@numba.njit(cache=True)
def outer(x):
    return inner(x) * 10.0
'''


def _fake_package(root, nested):
    """``root/fakecore``: the real core ``__init__.py``, modules a and b (``nested``: in
    subpackages ``scene`` and ``dynamics``), and stand-ins for the modules the ``__init__``
    imports names from (their kernels are not needed here). Returns the folder of a.py and
    the module path of b."""
    package = root / 'fakecore'
    package.mkdir()
    source = CORE_INIT.read_text(encoding='utf-8')
    (package / '__init__.py').write_text(source, encoding='utf-8')
    for node in ast.parse(source).body:
        if isinstance(node, ast.ImportFrom) and node.level == 1 and node.module:
            names = '\n'.join(f'{alias.name} = None' for alias in node.names)
            (package / f'{node.module}.py').write_text(names + '\n', encoding='utf-8')
    a_dir, b_dir = (package / 'scene', package / 'dynamics') if nested else (package, package)
    for folder in {a_dir, b_dir} - {package}:
        folder.mkdir()
        (folder / '__init__.py').write_text('', encoding='utf-8')
    (a_dir / 'a.py').write_text(A_PY.format(value=1.0), encoding='utf-8')
    (b_dir / 'b.py').write_text(B_PY.format(dots='..scene.' if nested else '.'),
                                encoding='utf-8')
    return a_dir, 'fakecore.dynamics.b' if nested else 'fakecore.b'


def _outer(root, numba_cache_dir, b_module):
    """``b_module``.outer(1.0), computed in a fresh interpreter."""
    env = dict(os.environ)
    env['PYTHONPATH'] = str(root)
    env['PYTHONDONTWRITEBYTECODE'] = '1'   # a same-size edit within a second: no stale .pyc
    env.pop('NUMBA_CACHE_DIR', None)
    env.pop('NUMBA_DISABLE_JIT', None)
    if numba_cache_dir is not None:
        env['NUMBA_CACHE_DIR'] = str(numba_cache_dir)
    result = subprocess.run(
        [sys.executable, '-c', f'import {b_module} as b; print(b.outer(1.0))'],
        cwd=root, env=env, capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    assert result.returncode == 0, result.stderr
    return float(result.stdout)


def _index_files(folder):
    return {p.name: p.stat().st_mtime_ns for p in folder.rglob('*.nbi')}


@pytest.mark.parametrize('layout', ['one_folder', 'subfolders'])
@pytest.mark.parametrize('location', ['in_tree', 'numba_cache_dir'])
def test_an_edit_to_a_callee_in_another_file_runs_the_new_code(tmp_path, location, layout):
    a_dir, b_module = _fake_package(tmp_path, nested=layout == 'subfolders')
    package = tmp_path / 'fakecore'
    numba_cache_dir = tmp_path / 'numba-cache' if location == 'numba_cache_dir' else None
    cache_root = numba_cache_dir if numba_cache_dir is not None else package

    assert _outer(tmp_path, numba_cache_dir, b_module) == 20.0
    written = _index_files(cache_root)
    # The kernels were cached where the case says (so the second run loads them) ...
    assert {name.split('-')[0] for name in written} == {'a.inner', 'b.outer'}, written
    if numba_cache_dir is not None:
        assert not list(package.rglob('__pycache__/*.nbi'))
    # ... and an unchanged package reuses that cache: nothing dropped, nothing rewritten.
    assert _outer(tmp_path, numba_cache_dir, b_module) == 20.0
    assert _index_files(cache_root) == written

    # Only a.py changes; b.py's own cache entry would still hold the old inner.
    (a_dir / 'a.py').write_text(A_PY.format(value=2.0), encoding='utf-8')
    assert _outer(tmp_path, numba_cache_dir, b_module) == 30.0

