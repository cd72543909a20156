"""asagao_ros.sweep: the same fades serially, on a 2-worker LocalCluster and on a cluster of
a dask scheduler and two dask workers (all on loopback) are bit-identical, a killed
worker's task is rerun and the sweep completes, and a second run of the same grid computes
nothing (the content-addressed cache). Pillar scene, 2 x 2 grid of
gammas, 1 h of plant time (two long steps), the rest-state solver of params/pillar.yaml.
"""
import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from asagao_ros import atlas, sweep

# Timings and the worker's name differ between runs by nature; everything else must not.
UNTIMED = ('wall_s', 'cpu_s', 'walls_s', 'worst_step_s', 'worker')


def _tasks():
    config = atlas.scene_config('pillar')
    return atlas.atlas_tasks(config, [0.5, 0.9], [0.0, 0.2], end_h=1.0)


def _assert_bitwise_equal(ours, theirs):
    assert len(ours) == len(theirs)
    for a, b in zip(ours, theirs):
        assert 'error' not in a, a.get('error')
        assert set(a) == set(b)
        for name in a:
            if name in UNTIMED:
                continue
            assert a[name].dtype == b[name].dtype and a[name].shape == b[name].shape, name
            assert a[name].tobytes() == b[name].tobytes(), name


@pytest.fixture(scope='module')
def serial(tmp_path_factory):
    """The grid run serially in this process: (results, stats, cache dir)."""
    cache = str(tmp_path_factory.mktemp('serial-cache'))
    results, stats = sweep.run(_tasks(), workers=1, cache_dir=cache, progress=False)
    return results, stats, cache


def test_serial_run_computes_every_fade(serial):
    results, stats, _ = serial
    assert (stats.where, stats.computed, stats.cached) == ('serial', 4, 0)
    for r in results:
        assert r['positions'].shape == (2, 84, 3)
        assert np.all(np.isfinite(r['positions']))
        assert r['worker'].item().endswith(f':{os.getpid()}')
    # Different gammas, different shapes: the tasks really differ.
    assert not np.array_equal(results[0]['positions'], results[1]['positions'])


def test_local_cluster_of_two_workers_is_bitwise_the_serial_run(serial, tmp_path):
    results, stats = sweep.run(_tasks(), workers=2, cache_dir=str(tmp_path), progress=False)
    assert (stats.where, stats.workers, stats.computed) == ('LocalCluster', 2, 4)
    # Run in the workers, not here.
    assert all(not r['worker'].item().endswith(f':{os.getpid()}') for r in results)
    _assert_bitwise_equal(results, serial[0])


def test_an_existing_cluster_is_bitwise_the_serial_run(serial, tmp_path):
    """A scheduler and two workers started as a cluster's are (dask scheduler, dask
    worker), on loopback, reached by --scheduler's address."""
    address_file = tmp_path / 'scheduler.json'
    quiet = dict(stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=str(tmp_path))
    scheduler = subprocess.Popen(
        [sys.executable, '-m', 'distributed.cli.dask_scheduler', '--host', '127.0.0.1',
         '--port', '0', '--dashboard-address', '127.0.0.1:0',
         '--scheduler-file', str(address_file)], **quiet)
    workers = subprocess.Popen(
        [sys.executable, '-m', 'distributed.cli.dask_worker', '--scheduler-file',
         str(address_file), '--host', '127.0.0.1', '--nworkers', '2', '--nthreads', '1',
         '--no-dashboard'], **quiet)
    try:
        deadline = time.monotonic() + 60
        while not address_file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        address = json.loads(address_file.read_text())['address']
        assert address.startswith('tcp://127.0.0.1:')
        from dask.distributed import Client
        with Client(address) as client:
            client.wait_for_workers(2, timeout=120)
        results, stats = sweep.run(_tasks(), scheduler=address, cache_dir=str(tmp_path),
                                   progress=False)
    finally:
        for process in (workers, scheduler):
            process.terminate()
            try:
                process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
    assert (stats.where, stats.workers, stats.computed) == (address, 2, 4)
    _assert_bitwise_equal(results, serial[0])


def test_a_killed_workers_task_is_rerun_and_the_sweep_completes(serial, tmp_path):
    cluster = sweep.local_cluster(2)
    from dask.distributed import Client
    client = Client(cluster)
    try:
        pids = client.run(os.getpid)
        out = {}

        def sweep_in_background():
            out['run'] = sweep.run(_tasks(), client=client, cache_dir=str(tmp_path),
                                   progress=False)

        thread = threading.Thread(target=sweep_in_background)
        thread.start()
        deadline = time.monotonic() + 60
        victim = None
        while victim is None and time.monotonic() < deadline:
            busy = [w for w, keys in client.processing().items() if keys]
            victim = busy[0] if busy else None
            time.sleep(0.01)
        assert victim is not None, 'no worker ever had a task'
        os.kill(pids[victim], signal.SIGKILL)
        thread.join(timeout=120)
        assert not thread.is_alive()
        results, stats = out['run']
        # The restarted worker too runs without the nanny's MALLOC_TRIM_THRESHOLD_ (which
        # costs these fades about 30 %, see sweep.local_cluster).
        client.wait_for_workers(2, timeout=60)
        envs = client.run(os.environ.get, 'MALLOC_TRIM_THRESHOLD_')
        assert len(envs) == 2 and set(envs.values()) == {None}, envs
    finally:
        client.close()
        cluster.close()
    assert stats.computed == 4
    assert stats.retried >= 1
    _assert_bitwise_equal(results, serial[0])


def test_every_fade_remembers_its_wall_time(serial):
    results, _, cache = serial
    sizes = sweep.load_sizes(cache)
    for task, result in zip(_tasks(), results):
        assert sizes[task.size_key()] == float(result['walls_s'][0])
    # Whatever the sources: a core edit keeps the sizes (not the results).
    assert _tasks()[0].size_key() != _tasks()[0].key()


def test_a_cluster_starts_the_largest_remembered_fade_first(serial, tmp_path):
    """Sizes remembered in the reverse of the grid's order: one worker, so the start order
    is the submission order, must run the grid backwards; the results stay the serial
    run's."""
    from dask.distributed import Client, get_task_stream
    tasks = _tasks()
    sweep.remember_sizes(str(tmp_path), {t.size_key(): float(i) for i, t in enumerate(tasks)})
    cluster = sweep.local_cluster(1)
    client = Client(cluster)
    try:
        with get_task_stream(client) as stream:
            results, stats = sweep.run(tasks, client=client, cache_dir=str(tmp_path),
                                       progress=False)
    finally:
        client.close()
        cluster.close()
    started = sorted(stream.data, key=lambda t: min(s['start'] for s in t['startstops']))
    expected = [f'asagao-fade-{t.key()}' for t in reversed(tasks)]
    assert [t['key'] for t in started] == expected
    assert stats.computed == 4
    _assert_bitwise_equal(results, serial[0])


def test_a_second_run_computes_nothing_and_an_interrupted_one_resumes(serial):
    first, _, cache = serial
    again, stats = sweep.run(_tasks(), workers=2, cache_dir=cache, progress=False)
    # No cluster was even started.
    assert (stats.computed, stats.cached, stats.where, stats.workers) == (0, 4, 'cache', 0)
    _assert_bitwise_equal(again, first)
    # A sweep stopped after three fades: only the missing one is computed.
    tasks = _tasks()
    missing = sweep.cache_path(cache, 'fade', tasks[2].key())
    os.remove(missing)
    resumed, stats = sweep.run(tasks, workers=1, cache_dir=cache, progress=False)
    assert (stats.computed, stats.cached) == (1, 3)
    assert os.path.exists(missing)
    _assert_bitwise_equal(resumed, first)


def test_the_key_is_the_content():
    a, b = _tasks()[:2]
    assert a.key() != b.key()                          # another gamma_i
    assert a.key() == sweep.FadeTask(a.config, a.hours, label='other').key()
    assert a.key('000000000000') != a.key()            # other sources
    shorter = sweep.FadeTask(a.config, a.hours[:1])
    assert shorter.key() != a.key() and shorter.family_key() == a.family_key()


def test_a_worker_with_other_sources_refuses_the_task():
    task = _tasks()[0]
    with pytest.raises(RuntimeError, match='other asagao_ros sources'):
        sweep.run_task(task, expected_digest='000000000000')


def test_a_refused_configuration_is_a_result_with_its_reason():
    task = _tasks()[0]
    bad = sweep.FadeTask(task.config.replace(tau_s=9e-4), task.hours)   # above the bloom's bound
    result = sweep.run_task(bad)
    assert 'unstable' in result['error'].item()


def test_the_atlas_writes_its_table_and_picture(serial, tmp_path):
    _, _, cache = serial
    atlas.main(['--scene', 'pillar', '--grid', '2x2', '--gamma-inner-range', '0.5', '0.9',
                '--gamma-outer-range', '0', '0.2', '--end-hours', '1', '--workers', '1',
                '--cache-dir', cache, '--no-progress', '--output-dir', str(tmp_path)])
    text = (tmp_path / 'atlas.md').read_text()
    rows = [line for line in text.splitlines() if line.startswith('| 0.')]
    assert len(rows) == 4
    # Every cell's crossings and inverted cells are 0 (the rest-state solver's promise).
    assert all(line.split('|')[11:13] == [' 0 ', ' 0 '] for line in rows), rows
    assert '4 from the cache' in text
    assert 'One fade per cell (no natural variation)' in text
    assert (tmp_path / 'img' / 'atlas-pillar.png').stat().st_size > 10_000


def _fake_fade(curl_deg, aperture):
    """A sweep result with just what the atlas reads (one long step)."""
    one = np.array
    return {'contacts': one([0]), 'bloom_flower_radius_m': one(0.03),
            'flower_radius_m': one([0.02]), 'tip_curl_deg': one([curl_deg]),
            'tip_height_m': one([0.04]), 'hours': one([5.0]), 'wall_s': one([1.0]),
            'cpu_s': one([1.0]), 'self_intersections': one([0]), 'inverted_cells': one([0]),
            'settled': one([True]), 'short_steps': one([10]),
            'descriptors': [{'aperture': aperture}]}


def test_an_atlas_cell_over_seeds_has_the_mean_spread_and_median_member():
    """A cell's seeds: the mean and sample standard deviation of curl and aperture, and
    the member with the median curl (the one drawn)."""
    cell = [_fake_fade(c, a) for c, a in ((500.0, 0.1), (300.0, 0.0), (400.0, 0.2))]
    s = atlas.cell_summary(cell)
    assert s['seeds'] == 3 and s['median'] == 2            # curl 400: the median member
    assert s['curl_mean_deg'] == pytest.approx(400.0)
    assert s['curl_sd_deg'] == pytest.approx(100.0)
    assert s['aperture_mean'] == pytest.approx(0.1)
    assert s['aperture_sd'] == pytest.approx(0.1)
    assert atlas.seed_count(atlas.scene_config('pillar'), 8) == 1   # nothing to sample
