"""ROS-free numerics of the asagao model: numpy arrays in, numpy arrays out.

- :mod:`.config`     every parameter of a scene (:class:`SimConfig`) and its domain
- :mod:`.topology`   nodes, springs, triangles with the paper's exact counts (Table 1)
- :mod:`.bloom`      the bloomed rest geometry built as the paper does (2.3)
- :mod:`.variation`  the seeded natural variation of the bloom's rest lengths
- :mod:`.wilt`       the contraction schedule f(t) (2.4 (2))
- :mod:`.kernels`    spring forces and the exponential integrator (2.4 (3)-(4))
- :mod:`.collision`  node-face collision and its cost cuts (2.4 (5), 2.5)
- :mod:`.relaxation` the stability loop of a long step (2.4 (6))
- :mod:`.stability`  the largest stable short step tau
- :mod:`.penetration` an independent check that no node is inside the petal
- :mod:`.descriptors` what a user sees, as numbers: aperture, diameter, height, r(z), curls
- :mod:`.model`      the static Model: structure, springs, masses, the bloom, the tau bound
- :mod:`.state`      the State that changes: positions, rest lengths, plant time, schedule
- :mod:`.newton`     the rest-state solver (contact and cell barriers, block Cholesky)
- :mod:`.simulation` the solver functions ``step(model, state)`` and ``Simulation``
"""
import hashlib as _hashlib
import os as _os

_STAMP = 'numba-sources.sha1'


def _sources_digest(here):
    """SHA-1 over the names and bytes of every .py file directly in ``here``."""
    digest = _hashlib.sha1()
    for name in sorted(_os.listdir(here)):
        if name.endswith('.py'):
            with open(_os.path.join(here, name), 'rb') as f:
                digest.update(name.encode() + f.read())
    return digest.hexdigest()


def _numba_cache_dirs(here):
    """The folders Numba may keep the cache of the kernels in ``here`` in, in the order
    Numba tries them: ``NUMBA_CACHE_DIR`` (numba.config.CACHE_DIR) joined with a subpath
    unique to the source folder (when set), the in-tree ``__pycache__``, and the user-wide
    cache (~/.cache/numba) joined with the same subpath (when ``__pycache__`` is
    read-only)."""
    from numba.core import config
    from numba.core.caching import UserProvidedCacheLocator
    from numba.misc.appdirs import AppDirs
    # The subpath depends only on the folder; the file name is a stand-in.
    subpath = UserProvidedCacheLocator.get_suitable_cache_subpath(
        _os.path.join(here, '__init__.py'))
    dirs = [_os.path.join(config.CACHE_DIR, subpath)] if config.CACHE_DIR else []
    dirs.append(_os.path.join(here, '__pycache__'))
    dirs.append(_os.path.join(AppDirs(appname='numba', appauthor=False).user_cache_dir,
                              subpath))
    return dirs


def _drop_stale_numba_cache(here=None):
    """Drop Numba's cached kernels of the package in ``here`` (default: this one) wherever
    they were compiled from other sources than the ones on disk now.

    Numba's on-disk cache (cache=True) is keyed on each kernel's own file, not on the
    kernels it calls from other files: after an edit to collision.py, relaxation.py's
    cached loop would still run the old collision code. So every cache folder of the
    package (:func:`_numba_cache_dirs`) carries a stamp, the digest of all the package's
    sources; where it differs from the sources on disk, that folder's ``.nbi``/``.nbc``
    files are removed and the stamp renewed. The folder Numba will write to (the first
    writable one) gets its stamp even before it holds a cache, so the cache it then
    receives is not taken for stale at the next start.
    """
    here = _os.path.dirname(_os.path.abspath(__file__)) if here is None else here
    digest = _sources_digest(here)
    have_target = False
    for cache in _numba_cache_dirs(here):
        if have_target and not _os.path.isdir(cache):
            continue  # Numba will not write there, and nothing is cached there
        stamp = _os.path.join(cache, _STAMP)
        try:
            with open(stamp) as f:
                if f.read() == digest:
                    have_target = True
                    continue
        except OSError:
            pass
        try:
            _os.makedirs(cache, exist_ok=True)
            for name in _os.listdir(cache):
                if name.endswith(('.nbi', '.nbc')):
                    _os.remove(_os.path.join(cache, name))
            with open(stamp, 'w') as f:
                f.write(digest)
            have_target = True
        except OSError:
            pass  # read-only: Numba cannot cache there either and tries the next folder


_drop_stale_numba_cache()

from .simulation import LongStepReport, SimConfig, Simulation  # noqa: E402,F401
