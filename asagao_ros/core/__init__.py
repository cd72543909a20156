"""ROS-free numerics of the asagao model: numpy arrays in, numpy arrays out.

The rooms, from the bottom (``msg_docs/architecture.md`` draws them):

- :mod:`.scene`     what is simulated: topology (Table 1), the bloom (2.3), the seeded
  variation, the opening, the wilt f(t) (2.4 (2)), the springs' forces (2.4 (3)), the
  configuration, the static Model and the State a step changes
- :mod:`.dynamics`  the paper's solver: the exponential integrator (2.4 (4)), node-face
  collision and its cost cuts (2.4 (5), 2.5), the stability loop (2.4 (6)), the tau bound
- :mod:`.newton`    the rest-state solver (not in the paper): contact and cell barriers
- :mod:`.linalg`    the Newton solver's block Cholesky and PSD projections
- :mod:`.geometry`  what the solvers and the audit share: a triangle's frame and closest
  point, the closest points of two segments, the tet volume and the cell's split into
  tets, the grid broad phase
- :mod:`.audit`     the independent oracle: exact crossings, inverted cells, curls,
  embedded nodes (shares no code with the solvers but :mod:`.geometry`, on purpose)
- :mod:`.simulation` ``step(model, state)`` and ``Simulation``; :mod:`.descriptors` what
  a user sees as numbers; :mod:`.parameters` the one parameter table; :mod:`.player`,
  :mod:`.clock`, :mod:`.garden`, :mod:`.warmup` what the node needs of the core
"""
import hashlib as _hashlib
import os as _os

_STAMP = 'numba-sources.sha1'


def source_folders(here):
    """``here`` and every package folder below it (those holding an ``__init__.py``)."""
    folders = []
    for root, dirs, files in _os.walk(here):
        dirs[:] = sorted(d for d in dirs if d != '__pycache__')
        if '__init__.py' in files:
            folders.append(root)
    return folders


def source_files(here):
    """``[(path relative to here, absolute path)]`` of every .py file of the package in
    ``here``, subfolders included, sorted by relative path."""
    found = []
    for folder in source_folders(here):
        for name in _os.listdir(folder):
            if name.endswith('.py'):
                path = _os.path.join(folder, name)
                found.append((_os.path.relpath(path, here).replace(_os.sep, '/'), path))
    return sorted(found)


def _sources_digest(here):
    """SHA-1 over the relative paths and bytes of every .py file of the package in
    ``here``, subfolders included."""
    digest = _hashlib.sha1()
    for name, path in source_files(here):
        with open(path, 'rb') as f:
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
    kernels it calls from other files: after an edit to dynamics/collision.py,
    dynamics/relaxation.py's cached loop would still run the old collision code. So every cache
    folder of every source folder of the package (:func:`_numba_cache_dirs`) carries a
    stamp, the digest of all the package's sources; where it differs from the sources on
    disk, that folder's ``.nbi``/``.nbc`` files are removed and the stamp renewed. The
    folder Numba will write to (the first writable one) gets its stamp even before it
    holds a cache, so the cache it then receives is not taken for stale at the next start.
    """
    here = _os.path.dirname(_os.path.abspath(__file__)) if here is None else here
    digest = _sources_digest(here)
    for folder in source_folders(here):
        _renew_stamps(folder, digest)


def _renew_stamps(folder, digest):
    # One source folder: Numba keeps its kernels' cache beside it (or in a place named
    # after it), so each folder's caches are checked on their own.
    have_target = False
    for cache in _numba_cache_dirs(folder):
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
