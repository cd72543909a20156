"""ROS-free numerics of the asagao model: numpy arrays in, numpy arrays out.

- :mod:`.topology`   nodes, springs, triangles with the paper's exact counts (Table 1)
- :mod:`.bloom`      the bloomed rest geometry built as the paper does (2.3)
- :mod:`.wilt`       the contraction schedule f(t) (2.4 (2))
- :mod:`.kernels`    spring forces and the exponential integrator (2.4 (3)-(4))
- :mod:`.collision`  node-face collision and its cost cuts (2.4 (5), 2.5)
- :mod:`.relaxation` the stability loop of a long step (2.4 (6))
- :mod:`.stability`  the largest stable short step tau
- :mod:`.penetration` an independent check that no node is inside the petal
- :mod:`.simulation` a scene's state and its long steps
"""
import hashlib as _hashlib
import os as _os


def _drop_stale_numba_cache():
    """Numba's on-disk cache (cache=True) is keyed on each kernel's own file, not on the
    kernels it calls from other files: after an edit to collision.py, relaxation.py's
    cached loop would still run the old collision code. So the cache of this package is
    dropped whenever any source file of it changes."""
    here = _os.path.dirname(_os.path.abspath(__file__))
    digest = _hashlib.sha1()
    for name in sorted(_os.listdir(here)):
        if name.endswith('.py'):
            with open(_os.path.join(here, name), 'rb') as f:
                digest.update(name.encode() + f.read())
    cache = _os.path.join(here, '__pycache__')
    stamp = _os.path.join(cache, 'numba-sources.sha1')
    try:
        with open(stamp) as f:
            if f.read() == digest.hexdigest():
                return
    except OSError:
        pass
    try:
        _os.makedirs(cache, exist_ok=True)
        for name in _os.listdir(cache):
            if name.endswith(('.nbi', '.nbc')):
                _os.remove(_os.path.join(cache, name))
        with open(stamp, 'w') as f:
            f.write(digest.hexdigest())
    except OSError:
        pass  # read-only install: numba then caches under NUMBA_CACHE_DIR or not at all


_drop_stale_numba_cache()

from .simulation import LongStepReport, SimConfig, Simulation  # noqa: E402,F401
