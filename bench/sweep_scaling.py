"""How a sweep's wall time scales with workers: 1 against 2 (and more), measured, and the
expected scaling on N cores from the measured task sizes.

    python bench/sweep_scaling.py [--scene pillar] [--grid 6x4] [--end-hours 5]
                                  [--gamma-inner-range LO HI] [--gamma-outer-range LO HI]
                                  [--workers 1,2] [--repeats 3] [--json]

The sweep is an atlas grid (:mod:`asagao_ros.atlas`: gamma_i x gamma_o over its ranges,
the scene's rest-state solver; by default the pillar's whole atlas), run with the cache
off. ``1`` is the plain serial executor (each fade
in this process, one after the other; its per-fade wall times are the task sizes); ``N >
1`` a LocalCluster of N single-threaded worker processes on 127.0.0.1, its start-up
(processes, imports, kernels loaded from Numba's cache; measured apart) included, as a
user waits for it.
Each mode is timed ``--repeats`` times, modes interleaved so that a change of the
machine's load hits all alike; the medians and their ratio are reported, with the load
average before and after (the cores may be shared) and a control: the same pure-Python
spin in 1 and in N processes at once, what the machine gives N processes right now. For a
cluster also the span without its start-up, the speed-up a longer sweep approaches.

The cluster runs the fades as a rerun of the grid does: their sizes remembered (from the
serial run of the same repeat), the largest first, one per worker at a time
(:func:`asagao_ros.sweep.longest_first`). From dask's task stream: each worker's busy time,
so the idle time is seen. A second control runs the sweep's own work: the median fade twice
in one process against once in each of 2 processes at once (what the cores give this
numeric work, which shares the memory bus and the last-level cache).

Expected scaling on N cores: the measured task sizes list-scheduled on N workers (each task
to the first free worker), largest first and in the grid's order (a first sweep of a grid),
plus the measured cluster start-up; the speed-up is the serial sum over that.
"""
import argparse
import os
import statistics
import sys
import tempfile
import time

import _common

from asagao_ros import atlas, sweep  # noqa: E402


def grid_tasks(scene, grid, end_h, inner_range=atlas.GAMMA_INNER_RANGE,
               outer_range=atlas.GAMMA_OUTER_RANGE):
    """The atlas tasks of ``scene`` on a ``grid`` (gamma_i count, gamma_o count) over the
    gamma ranges (default the atlas's)."""
    config = atlas.scene_config(scene)
    inner = atlas.grid_values(grid[0], *inner_range)
    outer = atlas.grid_values(grid[1], *outer_range)
    return atlas.atlas_tasks(config, inner, outer, end_h)


def serial_sweep(tasks):
    """The serial executor's sweep, each fade timed: (wall [s], per-task walls [s])."""
    sizes = []
    start = time.perf_counter()
    for task in tasks:
        t0 = time.perf_counter()
        result = sweep.run_task(task)
        if 'error' in result:
            raise RuntimeError(f'{task.label}: {result["error"]}')
        sizes.append(time.perf_counter() - t0)
    return time.perf_counter() - start, sizes


def cluster_sweep(tasks, workers, sizes):
    """A LocalCluster sweep of ``workers`` processes, cache off, the fades' ``sizes`` [s]
    remembered: (wall [s] with start-up, start-up [s]: the processes up and each one's
    kernels loaded, {worker: busy [s]} computing fades)."""
    from dask.distributed import get_task_stream
    with tempfile.TemporaryDirectory() as cache:
        sweep.remember_sizes(cache, {t.size_key(): s for t, s in zip(tasks, sizes)})
        start = time.perf_counter()
        with sweep.Executor(workers=workers) as executor:
            client = executor.client(warm=[(tasks[0].config.solver, False)])
            # Each worker loads the kernels once (what its first task would do anyway),
            # so that the start-up is counted apart from the fades.
            client.run(sweep._warm_up, tasks[0].config.solver, False)
            startup = time.perf_counter() - start
            with get_task_stream(client) as stream:
                _, stats = sweep.run(tasks, executor=executor, cache_dir=cache,
                                     use_cache=False, progress=False)
        assert stats.computed == len(tasks) and stats.workers == workers
        busy = {}
        for t in stream.data:
            busy[t['worker']] = busy.get(t['worker'], 0.0) + sum(
                s['stop'] - s['start'] for s in t['startstops'] if s['action'] == 'compute')
        return time.perf_counter() - start, startup, busy


def _spin(count):
    start = time.perf_counter()
    total = 0
    for i in range(count):
        total += i * i
    return time.perf_counter() - start


def machine_parallelism(processes, count=5_000_000):
    """How many cores the machine gives ``processes`` CPU-bound processes now: one spin
    of ``count`` steps after another in one process against ``processes`` spins in as many
    processes at once (1.0: no parallelism at all, ``processes``: all of it)."""
    import multiprocessing
    with multiprocessing.get_context('spawn').Pool(processes) as pool:
        pool.map(_spin, [1000] * processes)        # the processes are up before timing
        start = time.perf_counter()
        for _ in range(processes):
            _spin(count)
        serial = time.perf_counter() - start
        start = time.perf_counter()
        pool.map(_spin, [count] * processes, chunksize=1)
        parallel = time.perf_counter() - start
    return serial / parallel


_BARRIER = None


def _init_worker(solver, barrier):
    global _BARRIER
    sweep._warm_up(solver, False)
    _BARRIER = barrier


def _fade_times(task, copies, together):
    """Wall time [s] of ``copies`` fades of ``task`` here; ``together``: started at once
    with the other processes (a barrier), so none runs alone while another warms up."""
    if together:
        _BARRIER.wait()
    start = time.perf_counter()
    for _ in range(copies):
        sweep.run_task(task)
    return time.perf_counter() - start


def workload_parallelism(task, processes):
    """The control of the sweep's own work: ``task`` run ``processes`` times one after the
    other in one process against once in each of ``processes`` processes at once (1.0:
    no parallelism for this work, ``processes``: all of it). Every process has loaded the
    kernels before anything is timed."""
    import multiprocessing
    context = multiprocessing.get_context('spawn')
    barrier = context.Barrier(processes)
    with context.Pool(processes, initializer=_init_worker,
                      initargs=(task.config.solver, barrier)) as pool:
        serial = pool.apply(_fade_times, (task, processes, False))
        parallel = max(pool.starmap(_fade_times, [(task, 1, True)] * processes,
                                    chunksize=1))
    return serial / parallel


def list_schedule(sizes, workers):
    """Makespan [s] of ``sizes`` run in order on ``workers`` workers, each task to the
    first worker that is free."""
    free = [0.0] * workers
    for size in sizes:
        k = free.index(min(free))
        free[k] += size
    return max(free)


def expected_scaling(sizes, startup, counts):
    """{N: (expected wall [s], speed-up over the serial sum)} for the worker counts, the
    tasks largest first."""
    total = sum(sizes)
    ordered = sorted(sizes, reverse=True)
    out = {}
    for n in counts:
        wall = total if n == 1 else list_schedule(ordered, n) + startup
        out[n] = (wall, total / wall)
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--scene', default='pillar', choices=atlas.SCENES)
    parser.add_argument('--grid', type=atlas.parse_grid, default=atlas.DEFAULT_GRID,
                        metavar='IxO')
    parser.add_argument('--end-hours', type=float, default=None,
                        help='plant time of each fade [h] (default the whole fade)')
    parser.add_argument('--gamma-inner-range', type=float, nargs=2, metavar=('LO', 'HI'),
                        default=atlas.GAMMA_INNER_RANGE)
    parser.add_argument('--gamma-outer-range', type=float, nargs=2, metavar=('LO', 'HI'),
                        default=atlas.GAMMA_OUTER_RANGE)
    parser.add_argument('--workers', default='1,2',
                        help='comma-separated worker counts (1: serial)')
    parser.add_argument('--repeats', type=int, default=3)
    parser.add_argument('--json', action='store_true')
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error('--repeats must be >= 1')
    counts = [int(v) for v in args.workers.split(',')]
    tasks = grid_tasks(args.scene, args.grid, args.end_hours, args.gamma_inner_range,
                       args.gamma_outer_range)
    load_before = _common.machine_load()
    most = max(counts)
    control = [machine_parallelism(most)] if most > 1 else []
    # Kernels compiled (or loaded) before anything is timed, here and so in Numba's cache.
    sweep.run_task(tasks[0])
    walls = {n: [] for n in counts}
    spans = {n: [] for n in counts}
    startups, sizes, idle = [], None, {n: [] for n in counts if n > 1}
    # The cluster needs the sizes a rerun would remember: a serial sweep first if none.
    if 1 not in counts:
        _, sizes = serial_sweep(tasks)
    for _ in range(args.repeats):
        for n in counts:
            if n == 1:
                wall, sizes_now = serial_sweep(tasks)
                sizes = sizes_now if sizes is None else [
                    min(a, b) for a, b in zip(sizes, sizes_now)]
            else:
                wall, startup, busy = cluster_sweep(tasks, n, sizes)
                startups.append(startup)
                # Worker-seconds with no fade running, between start-up and the end.
                idle[n].append(n * (wall - startup) - sum(busy.values()))
            walls[n].append(wall)
            spans[n].append(wall - (startup if n > 1 else 0.0))
            if not args.json:
                print(f'{n} worker{"s" if n > 1 else ""}: {wall:.2f} s', file=sys.stderr,
                      flush=True)
    load_after = _common.machine_load()
    if most > 1:
        control.append(machine_parallelism(most))
    median_task = tasks[sorted(range(len(tasks)), key=sizes.__getitem__)[len(tasks) // 2]]
    workload = workload_parallelism(median_task, most) if most > 1 else None
    medians = {n: statistics.median(w) for n, w in walls.items()}
    span_medians = {n: statistics.median(w) for n, w in spans.items()}
    startup = statistics.median(startups) if startups else 0.0
    expected = expected_scaling(sizes, startup, sorted({1, 2, 4, 8, 16, len(tasks)}))
    first_sweep = {n: sum(sizes) / (list_schedule(sizes, n) + startup)
                   for n in counts if n > 1}
    base = medians.get(1)
    result = {
        'scene': args.scene, 'grid': list(args.grid), 'tasks': len(tasks),
        'end_h': args.end_hours or tasks[0].config.fade_duration_h,
        'solver': tasks[0].config.solver, 'repeats': args.repeats,
        'walls_s': {str(n): w for n, w in walls.items()},
        'median_s': {str(n): m for n, m in medians.items()},
        'speedup_over_serial': {str(n): base / m for n, m in medians.items()} if base else {},
        # Each repeat's serial and cluster runs are neighbours in time: the median of
        # their ratios is the least touched by a drifting load.
        'paired_speedup_median': {str(n): statistics.median(
            a / b for a, b in zip(walls[1], w)) for n, w in walls.items()} if base else {},
        'span_median_s': {str(n): m for n, m in span_medians.items()},
        'span_speedup_over_serial': {str(n): base / m for n, m in span_medians.items()}
        if base else {},
        'cluster_startup_s': startup,
        'task_s': {'min': min(sizes), 'median': statistics.median(sizes), 'max': max(sizes),
                   'sum': sum(sizes)},
        'idle_worker_s': {str(n): statistics.median(v) for n, v in idle.items()},
        'expected': {str(n): {'wall_s': w, 'speedup': s} for n, (w, s) in expected.items()},
        'expected_in_grid_order': {str(n): v for n, v in first_sweep.items()},
        'workload_parallelism': {'processes': most, 'task': median_task.label,
                                 'speedup': workload},
        'load_before': load_before, 'load_after': load_after, 'cpu': _common.cpu_name(),
        'machine_parallelism': {'processes': most, 'before': control[0] if control else None,
                                'after': control[-1] if control else None},
    }
    if args.json:
        _common.emit_json(result)
        return
    print(f"{args.scene}, {len(tasks)} fades ({args.grid[0]}x{args.grid[1]}, "
          f"{result['end_h']:g} h, {result['solver']}), median of {args.repeats}; load "
          f"average {load_before['load_1min']:.2f} before, {load_after['load_1min']:.2f} "
          f"after, {load_before['cores']} cores:")
    if control:
        print(f'  control: {most} spinning processes ran {control[0]:.2f}x / {control[-1]:.2f}x '
              'as fast as one (before / after)')
        print(f'  control: the median fade ({median_task.label}) in {most} processes at once '
              f'ran {workload:.2f}x as fast as one after the other')
    for n in counts:
        label = 'serial' if n == 1 else f'LocalCluster {n}'
        ratio = f"  {result['speedup_over_serial'][str(n)]:.2f}x" if base else ''
        span = (f"   without start-up {span_medians[n]:8.2f} s  "
                f"{result['span_speedup_over_serial'][str(n)]:.2f}x") if base and n > 1 else ''
        idle_s = (f"   idle {result['idle_worker_s'][str(n)]:.1f} worker-s"
                  if n > 1 else '')
        paired = (f"   each repeat's ratio, median {result['paired_speedup_median'][str(n)]:.2f}x"
                  if base and n > 1 else '')
        print(f'  {label:16s} {medians[n]:8.2f} s{ratio}{span}{idle_s}{paired}')
    t = result['task_s']
    print(f"task sizes {t['min']:.2f} / {t['median']:.2f} / {t['max']:.2f} s (min / median "
          f"/ max), {t['sum']:.1f} s in all; cluster start-up {startup:.2f} s")
    print('expected on N cores (these tasks list-scheduled largest first + start-up):')
    for n, (wall, speedup) in expected.items():
        print(f'  N {n:3d}: {wall:8.2f} s  {speedup:5.2f}x')
    for n, speedup in first_sweep.items():
        print(f'  in the grid\'s order (a first sweep), N {n}: {speedup:.2f}x')


if __name__ == '__main__':
    main()
