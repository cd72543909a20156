"""Many independent fades, on one core, a laptop's cores or a Dask cluster; no ROS here.

A sweep is a list of :class:`FadeTask` (one fade of one configuration each). :func:`run`
computes the ones not already in the content-addressed cache and returns every result in
task order:

- ``workers=1`` (and no scheduler): plain serial, in this process;
- ``workers=N`` (default: one per core): a ``dask.distributed.LocalCluster`` of N worker
  processes with one thread each, bound to 127.0.0.1, no dashboard;
- ``scheduler='tcp://HOST:PORT'``: an existing Dask cluster. Its workers must import
  this same checkout of ``asagao_ros``: a worker whose sources differ refuses the task.
  For example, in this checkout's virtualenv on each machine::

      dask scheduler --host HOST --port 8786 --dashboard-address 127.0.0.1:0
      dask worker tcp://HOST:8786 --nthreads 1 --nworkers CORES    # every machine
      python -m asagao_ros.atlas --scheduler tcp://HOST:8786

  (one thread per worker so each fade's wall time is its own). Give those workers a dask
  config file with ``distributed: nanny: pre-spawn-environ: MALLOC_TRIM_THRESHOLD_: null``
  (YAML), as :func:`local_cluster` does: the nanny's default costs these fades about 30 %.

On workers the fades run longest first: the sweep remembers each fade's wall time in
``sizes.json`` of the cache folder (keyed by the task without the sources' digest, so an
edit of the core keeps them), submits only as many tasks as the cluster has threads and the
next one when a worker is free. That is list scheduling in decreasing size, within 4/3 of
the best makespan; a grid never run before runs in its given order.

A task's key is the sha1 of its configuration, plant times, caps, the version of what a
task records (:data:`RESULT_VERSION`) and the digest of the sources its result depends on
(every file of ``asagao_ros/core``; a reference fade only the physics,
:func:`physics_digest`). Each result is written to the
cache by the client as soon as it arrives, so a rerun computes only what changed and an
interrupted sweep resumes where it stopped. A worker that dies mid-task (killed, out of
memory) is replaced by its nanny and the scheduler runs the task again elsewhere.

Results do not depend on where they ran: each task runs with one BLAS thread
(threadpoolctl) and the kernels are compiled without fastmath and without parallel loops,
so a fade is bit-identical serially, on a LocalCluster and on a cluster
(``test/test_sweep.py``).
"""
import dataclasses
import hashlib
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field

import numpy as np

CORE_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'core')
# The physics a dynamics fade depends on (not the Newton solver, not the node):
# what a reference fade (bench/reference.py) is keyed on.
# Paths relative to asagao_ros/core; a folder stands for every file in it.
PHYSICS_SOURCES = ('scene/', 'geometry/', 'dynamics/', 'model.py', 'simulation.py')
# Core files no fade of a sweep runs (the live node's pacing, the warm-up, the garden, the
# shape descriptors read off stored positions afterwards): left out of the core digest, so
# an edit there keeps every cached fade.
NOT_IN_A_FADE = ('descriptors.py', 'player.py', 'warmup.py', 'garden.py')
DIGEST_KINDS = ('core', 'physics')
# What run_task records, in the key: raised whenever _one_fade records something else, so
# that an edit elsewhere in this module (progress, executor) keeps the cache valid.
RESULT_VERSION = 3
# A task's wall times are its stepping only; the first task in a process would also pay
# for loading (or compiling) the kernels, so each process warms up a solver's kernels
# once, before its first fade with that solver.
_WARM = set()


def cpu_name():
    """The CPU's model name (from /proc/cpuinfo), or 'unknown CPU'."""
    try:
        with open('/proc/cpuinfo', encoding='utf-8') as f:
            for line in f:
                if line.startswith('model name'):
                    return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return 'unknown CPU'


def _digest(keep):
    # Over the relative paths and bytes of the core's files that ``keep(relative path)``.
    from .core import source_files
    digest = hashlib.sha1()
    for name, path in source_files(CORE_DIR):
        if keep(name):
            with open(path, 'rb') as f:
                digest.update(name.encode() + f.read())
    return digest.hexdigest()[:12]


def core_digest():
    """sha1 (12 hex digits) of every source file of ``asagao_ros/core`` (subfolders
    included) a fade runs (all but :data:`NOT_IN_A_FADE`): what a fade's result depends on
    (solvers included)."""
    return _digest(lambda name: name not in NOT_IN_A_FADE)


def physics_digest():
    """sha1 (12 hex digits) of the core's physics sources only (:data:`PHYSICS_SOURCES`),
    so a changed kernel makes a new reference but a solver edit does not."""
    return _digest(lambda name: name.startswith(PHYSICS_SOURCES))


_DIGESTS = {}


def digest_of(kind):
    """The digest named ``kind`` ('core' or 'physics'), read once per process: the sources
    this process runs, even if the files are edited while a sweep runs."""
    if kind not in DIGEST_KINDS:
        raise ValueError(f'digest kind must be one of {DIGEST_KINDS}, got {kind!r}')
    if kind not in _DIGESTS:
        _DIGESTS[kind] = core_digest() if kind == 'core' else physics_digest()
    return _DIGESTS[kind]


def plant_hours(config, end_h=None):
    """Plant times [h] of the long steps of a fade to ``end_h`` (default the whole fade)."""
    end = config.fade_duration_h if end_h is None else end_h
    count = int(round(end / config.long_step_h))
    return tuple(config.long_step_h * (k + 1) for k in range(count))


@dataclass(frozen=True)
class FadeTask:
    """One fade of one configuration: from the bloom through the long steps ending at
    ``hours`` [h] (ascending plant times).

    ``max_short_steps`` caps the short steps (or solver iterations) of each long step
    (None: the configuration's). ``equilibrium_residual`` also records the largest
    residual force of springs, gravity and resting contacts after each long step [N]
    (:func:`asagao_ros.core.simulation.equilibrium_residual`). ``repeats``: the fade
    is timed this many times (a fresh Simulation each), but only while one fade takes
    under ``repeat_below_s`` [s]; every repeat must end bit-identical to the first.
    ``digest_kind`` names the sources the result depends on. ``label`` is for the
    progress line only and is not part of the key.
    """

    config: object
    hours: tuple
    max_short_steps: int = None
    equilibrium_residual: bool = False
    repeats: int = 1
    repeat_below_s: float = math.inf
    digest_kind: str = 'core'
    label: str = field(default='', compare=False)

    def identity(self, digest=None):
        """The JSON-able description the key is the hash of."""
        return {'config': dataclasses.asdict(self.config),
                'hours': [round(float(h), 9) for h in self.hours],
                'max_short_steps': self.max_short_steps,
                'equilibrium_residual': self.equilibrium_residual,
                'repeats': self.repeats,
                'repeat_below_s': None if math.isinf(self.repeat_below_s)
                else self.repeat_below_s,
                'digest_kind': self.digest_kind, 'result_version': RESULT_VERSION,
                'digest': digest_of(self.digest_kind) if digest is None else digest}

    def key(self, digest=None):
        """16 hex digits naming this fade's result (``digest``: the sources' digest, to
        skip rereading them for every task of a sweep)."""
        text = json.dumps(self.identity(digest), sort_keys=True, default=str)
        return hashlib.sha1(text.encode()).hexdigest()[:16]

    def family_key(self, digest=None):
        """The key of the same fade without its plant times: every length of one
        configuration's fade shares it (a longer cached fade can serve a shorter one)."""
        return dataclasses.replace(self, hours=()).key(digest)

    def size_key(self):
        """The key of this fade whatever the sources: where its wall time is remembered
        (an edit of the core changes a fade's cost little, and its result entirely)."""
        return self.key(digest='')


# ----------------------------------------------------------------------------------------
# One task (runs in a worker, or in this process when serial)
# ----------------------------------------------------------------------------------------

def _warm_up(solver, residual):
    """Load (or compile) the kernels of a fade with ``solver`` (and of the equilibrium
    residual if ``residual``), once per process, untimed."""
    if (solver, residual) in _WARM:
        return
    from asagao_ros.core.simulation import SimConfig, Simulation
    sim = Simulation(SimConfig(scene='pillar', solver=solver, max_short_steps=20))
    sim.long_step()
    sim.self_intersections()
    sim.inverted_cells()
    sim.penetrations()
    if residual:
        sim.equilibrium_residual()
    _WARM.add((solver, residual))


def _one_fade(task, record):
    """Fade once; returns ((per-step record, bloom) or None, final positions [N, 3] m,
    total and slowest long step's wall time [s])."""
    from asagao_ros.core.simulation import Simulation
    sim = Simulation(task.config)
    steps = {name: [] for name in (
        'hours', 'short_steps', 'settled', 'hit_cap', 'contacts', 'wall_s', 'cpu_s',
        'residual_n', 'energy_j',
        'equilibrium_residual_n', 'self_intersections', 'inverted_cells', 'penetrations',
        'tip_radius_m', 'tip_height_m', 'tip_curl_deg', 'flower_radius_m', 'curls_deg',
        'positions')}
    bloom = dict(positions=sim.bloom_positions.copy(), **sim.tip_metrics())
    total = slowest = 0.0
    for h in task.hours:
        start, cpu = time.perf_counter(), time.process_time()
        report = sim.long_step(h - sim.plant_time_h, max_short_steps=task.max_short_steps)
        wall = time.perf_counter() - start
        cpu = time.process_time() - cpu
        total += wall
        slowest = max(slowest, wall)
        if not record:
            continue
        steps['hours'].append(sim.plant_time_h)
        steps['short_steps'].append(report.short_steps)
        steps['settled'].append(report.settled)
        steps['hit_cap'].append(report.hit_cap)
        steps['contacts'].append(report.contacts)
        steps['wall_s'].append(wall)
        steps['cpu_s'].append(cpu)
        steps['residual_n'].append(report.residual_n)
        steps['energy_j'].append(sim.energy())
        steps['equilibrium_residual_n'].append(
            sim.equilibrium_residual() if task.equilibrium_residual else math.nan)
        steps['self_intersections'].append(sim.self_intersections())
        steps['inverted_cells'].append(sim.inverted_cells())
        steps['penetrations'].append(sim.penetrations())
        for name, value in sim.tip_metrics().items():
            steps[name].append(value)
        steps['curls_deg'].append(sim.pillar_curls_deg())
        steps['positions'].append(sim.positions.copy())
    return (steps, bloom) if record else None, sim.positions.copy(), total, slowest


def run_task(task, expected_digest=None):
    """Run one :class:`FadeTask`; returns its result as ``{name: numpy array}``.

    Per long step (arrays of K): ``hours``, ``short_steps``, ``settled``, ``hit_cap``,
    ``contacts``, ``wall_s`` [s], ``cpu_s`` [s] (this process's CPU time: on a shared
    machine the cost of the step itself), ``residual_n`` [N] (the solver's), ``energy_j``
    [J] (elastic plus gravitational, :meth:`Simulation.energy`), and after it the
    exact audits ``self_intersections``, ``inverted_cells``, ``penetrations``, the tip
    metrics ``tip_radius_m``, ``tip_height_m``, ``tip_curl_deg``, ``flower_radius_m``,
    ``curls_deg`` [K, pillars], ``positions`` [K, N, 3] m and ``equilibrium_residual_n``
    (NaN unless asked for). Also ``bloom_positions`` and ``bloom_<metric>``, ``walls_s``
    (one total per timed repeat), ``worst_step_s`` (per repeat), ``worker`` (host:pid).
    A configuration the core refuses (ValueError) or that diverges (FloatingPointError)
    gives ``{'error': message}`` instead. ``expected_digest``: the client's digest of the
    task's sources; a worker with other sources raises rather than compute a wrong result.
    """
    from threadpoolctl import threadpool_limits
    if expected_digest is not None and digest_of(task.digest_kind) != expected_digest:
        raise RuntimeError(f'this worker ({_where()}) runs other asagao_ros sources than the '
                           f'client ({task.digest_kind} digest {digest_of(task.digest_kind)} '
                           f'against {expected_digest})')
    # One BLAS thread: a split dot product may round differently with more.
    with threadpool_limits(limits=1):
        _warm_up(task.config.solver, task.equilibrium_residual)
        try:
            (steps, bloom), final, total, slowest = _one_fade(task, record=True)
            walls, worst = [total], [slowest]
            # Only fades quicker than repeat_below_s are timed again (bounds the sweep).
            while len(walls) < task.repeats and walls[0] < task.repeat_below_s:
                _, again, total, slowest = _one_fade(task, record=False)
                if again.tobytes() != final.tobytes():
                    raise RuntimeError(f'{task.label or task.config}: a repeat of the fade '
                                       'ended elsewhere (the fade is not deterministic)')
                walls.append(total)
                worst.append(slowest)
        except (ValueError, FloatingPointError) as err:
            return {'error': np.asarray(f'{type(err).__name__}: {err}'),
                    'worker': np.asarray(_where())}
    out = {name: np.asarray(values) for name, values in steps.items()}
    if not task.hours:
        out['positions'] = np.zeros((0,) + bloom['positions'].shape)
        out['curls_deg'] = np.zeros((0, 1))
    out['bloom_positions'] = bloom.pop('positions')
    for name, value in bloom.items():
        out[f'bloom_{name}'] = np.asarray(value)
    out['walls_s'] = np.asarray(walls)
    out['worst_step_s'] = np.asarray(worst)
    out['worker'] = np.asarray(_where())
    return out


def _where():
    import socket
    return f'{socket.gethostname()}:{os.getpid()}'


# ----------------------------------------------------------------------------------------
# The cache
# ----------------------------------------------------------------------------------------

def default_cache_dir():
    """$ASAGAO_SWEEP_CACHE, else ``sweep/`` in the package's cache folder
    (:func:`asagao_ros.core.model.bloom_cache_dir`)."""
    from asagao_ros.core.model import bloom_cache_dir
    return os.environ.get('ASAGAO_SWEEP_CACHE') or os.path.join(bloom_cache_dir(), 'sweep')


def cache_path(cache_dir, prefix, key):
    """Where the result of key ``key`` is stored."""
    return os.path.join(cache_dir, f'{prefix}-{key}.npz')


def load_result(path):
    """A stored result as ``{name: numpy array}``, or None if absent or unreadable."""
    try:
        with np.load(path, allow_pickle=False) as data:
            return {name: data[name] for name in data.files}
    except (OSError, ValueError, EOFError):
        return None


def store_result(path, result):
    """Write a result atomically (a sweep killed mid-write leaves no half file)."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    tmp = f'{path}.{os.getpid()}.tmp.npz'
    np.savez_compressed(tmp, **result)
    os.replace(tmp, path)


SIZES_FILE = 'sizes.json'


def load_sizes(cache_dir):
    """{:meth:`FadeTask.size_key`: wall time [s]} of the fades computed with this cache
    folder ({} if none or unreadable)."""
    try:
        with open(os.path.join(cache_dir, SIZES_FILE), encoding='utf-8') as f:
            sizes = json.load(f)
    except (OSError, ValueError):
        return {}
    return sizes if isinstance(sizes, dict) else {}


def remember_sizes(cache_dir, sizes):
    """Merge ``sizes`` ({size key: wall time [s]}) into the cache folder's record,
    atomically (a lost update of a concurrent sweep only costs an ordering)."""
    merged = dict(load_sizes(cache_dir), **sizes)
    os.makedirs(cache_dir, exist_ok=True)
    path = os.path.join(cache_dir, SIZES_FILE)
    tmp = f'{path}.{os.getpid()}.tmp'
    with open(tmp, 'w', encoding='utf-8') as f:
        json.dump(merged, f, sort_keys=True)
    os.replace(tmp, path)


def longest_first(tasks, sizes):
    """Indices of ``tasks`` in the order a cluster should start them: those of unknown
    size first (in their order: they may be large), then by remembered size, largest
    first (``sizes`` as :func:`load_sizes` returns)."""
    known = [sizes.get(t.size_key()) for t in tasks]
    return sorted(range(len(tasks)), key=lambda i: (known[i] is not None, -(known[i] or 0.0)))


# ----------------------------------------------------------------------------------------
# The sweep
# ----------------------------------------------------------------------------------------

@dataclass
class SweepStats:
    """What one :func:`run` did: tasks in all, found in the cache, computed, computed
    again after their worker died, and its wall time [s] (start-up included)."""

    tasks: int = 0
    cached: int = 0
    computed: int = 0
    retried: int = 0
    workers: int = 0
    where: str = ''
    wall_s: float = 0.0


class Progress:
    """A one-line progress bar on a stream (redrawn in place on a terminal, one line per
    finished fade otherwise)."""

    def __init__(self, total, *, done=0, stream=None, enabled=True, width=30):
        self.total, self.done = total, done
        self.stream = sys.stderr if stream is None else stream
        self.enabled = enabled and total > 0
        self.width = width
        self.start = time.perf_counter()
        self.fresh = 0
        self.tty = hasattr(self.stream, 'isatty') and self.stream.isatty()
        if self.enabled and self.done:
            self._draw('')

    def advance(self, label=''):
        """One more fade finished."""
        self.done += 1
        self.fresh += 1
        if self.enabled:
            self._draw(label)

    def _draw(self, label):
        elapsed = time.perf_counter() - self.start
        filled = int(self.width * self.done / self.total)
        left = self.total - self.done
        eta = f', {elapsed / self.fresh * left:.0f} s left' if self.fresh and left else ''
        line = (f'[{"#" * filled}{"." * (self.width - filled)}] {self.done}/{self.total} '
                f'fades, {elapsed:.0f} s{eta}' + (f'  {label}' if label else ''))
        end = '' if self.tty and self.done < self.total else '\n'
        self.stream.write(('\r\x1b[K' if self.tty else '') + line + end)
        self.stream.flush()


def local_cluster(workers):
    """A LocalCluster of ``workers`` processes with one thread each, on 127.0.0.1 only
    (scheduler and workers), without a dashboard."""
    import logging

    import dask
    from dask.distributed import LocalCluster
    # The scheduler's HTTP server (health routes only, the dashboard is off) on a free
    # loopback port, not 8787: two sweeps at once do not collide. The nanny's
    # MALLOC_TRIM_THRESHOLD_=65536 is dropped: setting it also pins glibc's mmap threshold
    # at 128 KiB, so every large array of a Newton iteration is a fresh mmap with its page
    # faults (two flower fades at once took 29 s each against 21 s; bench/sweep_scaling).
    # The nanny reads it when made, so a restarted worker keeps it off too.
    with dask.config.set({'distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_': None}):
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                            host='127.0.0.1', scheduler_port=0, dashboard_address=None,
                            scheduler_kwargs={'dashboard_address': '127.0.0.1:0'},
                            silence_logs=logging.ERROR)


class Executor:
    """Where a sweep's fades run, shared by several :func:`run` calls: serially here
    (``workers=1``), a LocalCluster of ``workers`` processes (default one per core), the
    cluster of ``scheduler`` ('tcp://HOST:PORT') or an existing dask ``client``. The
    cluster or connection is made on first need (a sweep found in the cache starts
    nothing) and closed by :meth:`close` (or the ``with`` block) if it made it."""

    def __init__(self, workers=None, scheduler=None, client=None):
        self.workers, self.scheduler, self._client = workers, scheduler, client
        self._own = []

    @property
    def serial(self):
        """True when the fades run in this process."""
        return self._client is None and self.scheduler is None and \
            (self.workers or os.cpu_count()) == 1

    @property
    def where(self):
        """'serial', 'LocalCluster' or the scheduler's address."""
        if self.serial:
            return 'serial'
        if self._client is not None and not self._own:
            return str(self._client.scheduler.address)
        return 'LocalCluster' if self.scheduler is None else str(self.scheduler)

    def client(self, warm=()):
        """The dask Client, made now if needed. ``warm``: (solver, residual) pairs whose
        kernels are compiled here first, so that a new LocalCluster's workers load them
        from Numba's on-disk cache instead of each compiling them again."""
        if self._client is None:
            from dask.distributed import Client
            if self.scheduler is None:
                for solver, residual in sorted(set(warm)):
                    _warm_up(solver, residual)
                cluster = local_cluster(self.workers or os.cpu_count())
                self._own.append(cluster)
                self._client = Client(cluster)
            else:
                self._client = Client(self.scheduler)
            self._own.insert(0, self._client)
        return self._client

    def close(self):
        """Close the client and cluster this executor made (not a caller's client)."""
        for thing in self._own:
            thing.close()
        if self._own:
            self._client = None
        self._own = []

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def run(tasks, *, workers=None, scheduler=None, client=None, executor=None, cache_dir=None,
        prefix='fade', use_cache=True, progress=True, stream=None):
    """Results of ``tasks`` (a list of :class:`FadeTask`), in order, and a
    :class:`SweepStats`.

    Cached results are read from ``cache_dir`` (default :func:`default_cache_dir`, files
    ``<prefix>-<key>.npz``); the others run on ``executor`` (default a new
    :class:`Executor` of ``workers``, ``scheduler`` or ``client``, closed at the end).
    Each is stored as it arrives, with its ``key`` and ``family_key``
    (``use_cache=False``: nothing is read, everything is computed and stored). A task
    that raises stops the sweep with its error; a worker that dies is replaced and its
    task rerun.
    """
    start = time.perf_counter()
    cache_dir = default_cache_dir() if cache_dir is None else cache_dir
    digests = {kind: digest_of(kind) for kind in {t.digest_kind for t in tasks}}
    keys = [t.key(digests[t.digest_kind]) for t in tasks]
    paths = [cache_path(cache_dir, prefix, k) for k in keys]
    results = [load_result(p) if use_cache else None for p in paths]
    # Two equal tasks in one sweep are one fade.
    todo = {}
    for i, r in enumerate(results):
        if r is None:
            todo.setdefault(keys[i], []).append(i)
    stats = SweepStats(tasks=len(tasks), cached=len(tasks) - sum(map(len, todo.values())))
    bar = Progress(len(tasks), done=stats.cached, stream=stream, enabled=progress)
    learned = {}    # {size key: wall [s]} of the fades computed now, written once at the end

    def finish(key, result, label):
        task = tasks[todo[key][0]]
        result = dict(result, key=np.asarray(key),
                      family_key=np.asarray(task.family_key(digests[task.digest_kind])))
        store_result(paths[todo[key][0]], result)
        if 'walls_s' in result:
            learned[task.size_key()] = float(result['walls_s'][0])
        for i in todo[key]:
            results[i] = result
        stats.computed += 1
        bar.advance(label)

    mine = executor is None
    executor = Executor(workers, scheduler, client) if mine else executor
    try:
        if not todo:
            stats.where = 'cache'
        elif executor.serial:
            stats.workers, stats.where = 1, 'serial'
            for key, idx in todo.items():
                task = tasks[idx[0]]
                finish(key, run_task(task), task.label)
        else:
            dask_client = executor.client(warm=[(tasks[i[0]].config.solver,
                                                 tasks[i[0]].equilibrium_residual)
                                                for i in todo.values()])
            stats.where = executor.where
            stats.workers = len(dask_client.scheduler_info(n_workers=-1)['workers'])
            _run_on(dask_client, tasks, todo, digests, finish, stats, load_sizes(cache_dir))
    finally:
        # Also when interrupted: the fades that finished order the resumed sweep.
        if learned:
            remember_sizes(cache_dir, learned)
        if mine:
            executor.close()
    stats.wall_s = time.perf_counter() - start
    return results, stats


def _run_on(client, tasks, todo, digests, finish, stats, sizes):
    """Run the ``todo`` fades on ``client``'s cluster, longest first, one per worker
    thread at a time. Held back here, not queued on the scheduler: its queue gives each
    worker ceil(1.1 x threads) tasks at once, so a fade could wait behind a long one
    while the other worker idles."""
    from dask.distributed import as_completed
    keys = list(todo)
    order = iter([keys[i] for i in longest_first([tasks[todo[k][0]] for k in keys], sizes)])
    futures = {}
    pending = as_completed()

    def submit_next():
        key = next(order, None)
        if key is None:
            return
        task = tasks[todo[key][0]]
        # pure=False with a fixed key: the scheduler keys the task by content too, and
        # the client's digest rides along so a worker with other sources refuses it.
        future = client.submit(run_task, task, digests[task.digest_kind],
                               key=f'asagao-fade-{key}', pure=False)
        futures[future] = key
        pending.add(future)

    try:
        for _ in range(max(1, sum(client.nthreads().values()))):
            submit_next()
        for future in pending:
            key = futures[future]
            finish(key, future.result(), tasks[todo[key][0]].label)
            submit_next()
        stats.retried = sum(client.run_on_scheduler(
            _suspicious, keys=[f.key for f in futures]).values())
    finally:
        for future in futures:
            future.release()


def _suspicious(dask_scheduler, keys):
    """{key: 1} for each task the scheduler had to run again after its worker died."""
    out = {}
    for key in keys:
        ts = dask_scheduler.tasks.get(key)
        out[key] = int(ts is not None and ts.suspicious > 0)
    return out


# ----------------------------------------------------------------------------------------
# The command-line side shared by the atlas and the benches
# ----------------------------------------------------------------------------------------

def add_arguments(parser):
    """Add the executor's options (--workers, --scheduler, --cache-dir, --no-cache,
    --no-progress) to an argparse parser."""
    group = parser.add_argument_group('where the fades run')
    group.add_argument('--workers', type=int, default=None,
                       help='worker processes of a LocalCluster on 127.0.0.1 (default: one '
                            'per core; 1: serial in this process)')
    group.add_argument('--scheduler', default=None, metavar='tcp://HOST:PORT',
                       help='an existing Dask scheduler (its workers must run this checkout)')
    group.add_argument('--cache-dir', default=None,
                       help='where results are cached (default $ASAGAO_SWEEP_CACHE or '
                            '~/.cache/asagao_ros/sweep)')
    group.add_argument('--no-cache', action='store_true',
                       help='compute every fade again (results are still stored)')
    group.add_argument('--no-progress', action='store_true', help='no progress bar')
    return parser


def options(args):
    """The keyword arguments of :func:`run` but the executor, from parsed
    :func:`add_arguments` options."""
    return dict(cache_dir=args.cache_dir, use_cache=not args.no_cache,
                progress=not args.no_progress)


def executor_from(args):
    """An :class:`Executor` from parsed :func:`add_arguments` options."""
    if args.workers is not None and args.workers < 1:
        raise SystemExit('--workers must be >= 1')
    return Executor(workers=args.workers, scheduler=args.scheduler)
