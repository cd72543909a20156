"""The reference fade every accuracy figure is measured against, and the error measure.

    python bench/reference.py --scene flower|pillar|both [--hours 5] [--cap 5000]
                              [--workers N | --scheduler tcp://HOST:PORT]   # compute and cache

The reference is the rest state of every long step (:mod:`asagao_ros.core.newton`, the
default solver, each long step warm-started from the last) on the same scene and gammas,
solved to a force residual of ``REFERENCE_RESIDUAL_N``, 1e-9 N (1,000 times below the
default stopping rule), with a cap of ``--cap`` Newton iterations per long step. The paper's
dynamics are measured against it: how far their delta_x rule stops from rest.

Computed through :mod:`asagao_ros.sweep` (several references at once run in parallel) and
cached under ``bench/.cache/`` keyed by the configuration, the plant times, the residual,
the cap and the source of the whole core (an edit to a kernel or to the solver makes a new
reference: the flower is multistable, so the solver's path picks its rest state).

Error of a run against the reference, per long step: RMS and largest node distance [mm],
tip curl difference [deg] (largest over the pillars) and the run's largest residual force
[N] (springs, gravity and resting contacts; :func:`asagao_ros.core.simulation.equilibrium_residual`). Runs
at another resolution D are compared at the nodes of the common cross-sections.
"""
import argparse
import glob
import os

import numpy as np

import _common  # noqa: F401  (puts the repository on sys.path)

from asagao_ros import sweep  # noqa: E402
from asagao_ros.core.simulation import SimConfig  # noqa: E402

CACHE_DIR = os.path.join(_common.BENCH, '.cache')
CACHE_PREFIX = 'reference'
REFERENCE_RESIDUAL_N = 1e-9
DEFAULT_CAP = {'pillar': 5_000, 'flower': 5_000}
plant_hours = sweep.plant_hours
# Per-long-step arrays of a stored reference (a longer one is cut to a shorter fade's).
_PER_STEP = ('hours', 'positions', 'residual_n', 'short_steps', 'curls_deg', 'wall_s')


def reference_config(config):
    """The configuration the reference runs with: the run's scene and physics, the rest
    state (Newton) and the reference's stopping rule (the run's solver is dropped)."""
    return config.replace(solver='newton', residual_tolerance_n=REFERENCE_RESIDUAL_N,
                          audit_crossings=False)


def reference_task(config, *, end_h=None, cap=None):
    """The :class:`asagao_ros.sweep.FadeTask` of ``config``'s reference fade to ``end_h``
    (default the whole fade), ``cap`` Newton iterations per long step at most."""
    cfg = reference_config(config)
    cap = DEFAULT_CAP[cfg.scene] if cap is None else int(cap)
    return sweep.FadeTask(cfg, plant_hours(cfg, end_h), max_short_steps=cap,
                          equilibrium_residual=True, digest_kind='core',
                          label=f'reference {cfg.scene}')


def _as_reference(result, steps=None):
    """A sweep result as the reference dict (its residual is Newton's own: springs,
    gravity, contact and cell barriers), cut to its first ``steps`` long steps."""
    n = len(result['hours']) if steps is None else steps
    out = {name: result[name][:n] for name in _PER_STEP}
    out['bloom'] = result['bloom_positions']
    out['config_key'] = result['family_key']
    return out


def _longer_cached(task):
    """A cached reference of the same configuration and cap over more long steps, or None."""
    family = task.family_key()
    for path in sorted(glob.glob(os.path.join(CACHE_DIR, f'{CACHE_PREFIX}-*.npz'))):
        data = sweep.load_result(path)
        if data is not None and 'family_key' in data and \
                str(data['family_key']) == family and len(data['hours']) >= len(task.hours):
            return data
    return None


def load_or_compute_many(configs, *, end_h=None, cap=None, verbose=False, executor=None,
                         **run_options):
    """The references of ``configs`` (a list; ``end_h`` and ``cap`` a value or a list of
    one per config), computed as one sweep (:mod:`asagao_ros.sweep`: in parallel, on
    ``executor`` or the one ``run_options`` name) where ``bench/.cache`` does not hold
    them already; a longer cached fade of the same configuration serves a shorter one."""
    count = len(configs)
    ends = end_h if isinstance(end_h, (list, tuple)) else [end_h] * count
    caps = cap if isinstance(cap, (list, tuple)) else [cap] * count
    tasks = [reference_task(c, end_h=e, cap=k) for c, e, k in zip(configs, ends, caps)]
    refs = [None] * count
    missing = []
    for i, task in enumerate(tasks):
        if os.path.exists(sweep.cache_path(CACHE_DIR, CACHE_PREFIX, task.key())):
            missing.append(i)       # exactly this fade is cached: the sweep reads it
            continue
        longer = _longer_cached(task)
        if longer is not None:
            refs[i] = _as_reference(longer, len(task.hours))
        else:
            missing.append(i)
    results, _ = sweep.run([tasks[i] for i in missing], executor=executor,
                           cache_dir=CACHE_DIR, prefix=CACHE_PREFIX,
                           progress=verbose or run_options.pop('progress', False),
                           **run_options)
    for i, result in zip(missing, results):
        if 'error' in result:
            raise RuntimeError(f'{tasks[i].label}: {result["error"]}')
        refs[i] = _as_reference(result)
    return refs


def load_or_compute(config, *, end_h=None, cap=None, verbose=False, **run_options):
    """The reference of ``config``'s scene: dict with ``hours`` [K], ``positions``
    [K, N, 3] m, ``residual_n`` [K] (springs, gravity and resting contacts),
    ``short_steps`` [K], ``curls_deg`` [K, P], ``wall_s`` [K], ``bloom`` [N, 3]. Computed
    once (on the executor of ``run_options``), then read from ``bench/.cache``."""
    return load_or_compute_many([config], end_h=end_h, cap=cap, verbose=verbose,
                                **run_options)[0]


def comparable_nodes(topology_run, topology_ref):
    """Index arrays (run, ref) of the nodes at the same height fraction s / D of the same
    column (columns are numbered alike at every D): every node when D agrees, the common
    cross-sections when not."""
    d_run, d_ref = topology_run.sections, topology_ref.sections
    if d_run == d_ref:
        idx = np.arange(topology_run.node_count)
        return idx, idx
    num = topology_run.node_section.astype(np.int64) * d_ref
    keep = np.flatnonzero(num % d_run == 0)
    key_run = topology_run.node_column[keep].astype(np.int64) * 100000 + num[keep] // d_run
    key_ref = (topology_ref.node_column.astype(np.int64) * 100000
               + topology_ref.node_section)
    lookup = {int(k): i for i, k in enumerate(key_ref)}
    pairs = [(int(r), lookup[int(k)]) for r, k in zip(keep, key_run) if int(k) in lookup]
    run_idx, ref_idx = (np.array(v, dtype=np.int64) for v in zip(*pairs))
    return run_idx, ref_idx


def step_error(sim, reference, k, nodes=None):
    """Error of ``sim`` (at the plant time of reference long step ``k``) against the
    reference: dict of rms_mm, max_mm, curl_deg, residual_n."""
    run_idx, ref_idx = nodes if nodes is not None else (slice(None), slice(None))
    d = np.linalg.norm(sim.positions[run_idx] - reference['positions'][k][ref_idx], axis=1)
    curl = float(np.max(np.abs(sim.pillar_curls_deg() - reference['curls_deg'][k])))
    return {'rms_mm': float(np.sqrt(np.mean(d ** 2)) * 1e3), 'max_mm': float(d.max() * 1e3),
            'curl_deg': curl, 'residual_n': sim.equilibrium_residual()}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--scene', default='flower', choices=('pillar', 'flower', 'both'))
    parser.add_argument('--hours', type=float, default=None)
    parser.add_argument('--cap', type=int, default=None)
    sweep.add_arguments(parser)
    args = parser.parse_args(argv)
    scenes = ('pillar', 'flower') if args.scene == 'both' else (args.scene,)
    options = sweep.options(args)
    options.pop('cache_dir')    # references live in bench/.cache
    with sweep.executor_from(args) as executor:
        refs = load_or_compute_many([SimConfig(scene=s) for s in scenes], end_h=args.hours,
                                    cap=args.cap, executor=executor, **options)
    for scene, ref in zip(scenes, refs):
        print(f'reference {scene}:')
        for h, r, n, w in zip(ref['hours'], ref['residual_n'], ref['short_steps'],
                              ref['wall_s']):
            print(f'{h:4.1f} h  {int(n):6d} Newton iterations  {w:7.1f} s  residual {r:.2e} N')


if __name__ == '__main__':
    main()
