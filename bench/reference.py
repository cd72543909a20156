"""The reference fade every accuracy figure is measured against, and the error measure.

    python bench/reference.py --scene flower [--hours 5] [--cap 400000]   # compute and cache

The reference is the paper's own dynamics (the exponential integrator, 2.4 (3)-(6)) on the
same scene, gammas and contacts, run per long step to a force residual of
``REFERENCE_RESIDUAL_N`` (the stopping rule delta_x = residual tau / c: an overdamped node
moves F tau / c per short step), with a cap of ``--cap`` short steps per long step. The
rest state is not unique (the petal can buckle more than one way), and the dynamics define
which one the flower reaches: that is why the reference is the integrator and not the
equilibrium solver. Where the contacts chatter (a node sliding across a face edge, where
the penalty's force field has no zero) the dynamics never settle; the reference is then
where they are at the cap, and its own residual is stored beside it, so a table can say
where no rest state exists.

Cached under ``bench/.cache/`` keyed by the configuration, the plant times, the residual,
the cap and the source of the core's physics (an edit to a kernel makes a new reference).

Error of a run against the reference, per long step: RMS and largest node distance [mm],
tip curl difference [deg] (largest over the pillars) and the run's largest residual force
[N] (springs, gravity and resting contacts; :func:`quasistatic.equilibrium_residual`). Runs
at another resolution D are compared at the nodes of the common cross-sections.
"""
import argparse
import dataclasses
import hashlib
import json
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..'))

from asagao_ros.core import quasistatic  # noqa: E402
from asagao_ros.core.simulation import SimConfig, Simulation  # noqa: E402

CACHE_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), '.cache')
REFERENCE_RESIDUAL_N = 1e-8
DEFAULT_CAP = {'pillar': 1_000_000, 'flower': 250_000}
# The physics a reference depends on (not the solver, not the node).
_PHYSICS = ('topology.py', 'bloom.py', 'wilt.py', 'kernels.py', 'collision.py',
            'relaxation.py', 'simulation.py', 'stability.py')


def physics_digest():
    """sha1 of the core's physics sources, so a changed kernel makes a new reference."""
    here = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'asagao_ros', 'core')
    digest = hashlib.sha1()
    for name in _PHYSICS:
        with open(os.path.join(here, name), 'rb') as f:
            digest.update(name.encode() + f.read())
    return digest.hexdigest()[:12]


def reference_config(config):
    """The configuration the reference runs with: the run's scene and physics, the
    paper's dynamics, and the reference's stopping rule (solver fields are dropped)."""
    cfg = config
    if hasattr(cfg, 'solver'):
        cfg = cfg.replace(solver='dynamics')
    return cfg.replace(delta_x_m=REFERENCE_RESIDUAL_N * cfg.tau_s / _damping(cfg),
                       audit_crossings=False)


def _damping(cfg):
    k_max = max(cfg.k_pillar_along, cfg.k_pillar_across, cfg.k_pillar_diagonal,
                cfg.k_membrane_along, cfg.k_membrane_across, cfg.k_membrane_diagonal)
    return cfg.alpha * math.sqrt(k_max * cfg.node_mass_kg)


def _key(cfg, hours, cap):
    fields = dataclasses.asdict(cfg)
    text = json.dumps([fields, [round(h, 9) for h in hours], cap, physics_digest()],
                      sort_keys=True, default=str)
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def plant_hours(cfg, end_h=None):
    """Plant times [h] of the long steps of a fade to ``end_h`` (default the fade)."""
    end = cfg.fade_duration_h if end_h is None else end_h
    count = int(round(end / cfg.long_step_h))
    return [cfg.long_step_h * (k + 1) for k in range(count)]


def load_or_compute(config, *, end_h=None, cap=None, verbose=False):
    """The reference of ``config``'s scene: dict with ``hours`` [K], ``positions``
    [K, N, 3] m, ``residual_n`` [K], ``short_steps`` [K], ``curls_deg`` [K, P],
    ``bloom`` [N, 3]. Computed once, then read from ``bench/.cache``."""
    cfg = reference_config(config)
    hours = plant_hours(cfg, end_h)
    cap = DEFAULT_CAP[cfg.scene] if cap is None else int(cap)
    key = _key(cfg, hours, cap)
    path = os.path.join(CACHE_DIR, f'reference-{cfg.scene}-{key}.npz')
    if os.path.exists(path):
        with np.load(path) as data:
            return {name: data[name] for name in data.files}
    # A longer cached fade of the same configuration serves a shorter one.
    for name in sorted(os.listdir(CACHE_DIR)) if os.path.isdir(CACHE_DIR) else ():
        if not name.startswith(f'reference-{cfg.scene}-'):
            continue
        with np.load(os.path.join(CACHE_DIR, name)) as data:
            if str(data['config_key']) == _key(cfg, [], cap) and \
                    len(data['hours']) >= len(hours):
                n = len(hours)
                return {k: (data[k][:n] if k in ('hours', 'positions', 'residual_n',
                                                  'short_steps', 'curls_deg', 'wall_s')
                            else data[k]) for k in data.files}
    sim = Simulation(cfg)
    out = {'hours': [], 'positions': [], 'residual_n': [], 'short_steps': [],
           'curls_deg': [], 'wall_s': []}
    for h in hours:
        start = time.perf_counter()
        report = sim.long_step(h - sim.plant_time_h, max_short_steps=cap)
        wall = time.perf_counter() - start
        residual = quasistatic.equilibrium_residual(sim)
        out['hours'].append(h)
        out['positions'].append(sim.positions.copy())
        out['residual_n'].append(residual)
        out['short_steps'].append(report.short_steps)
        out['curls_deg'].append(sim.pillar_curls_deg())
        out['wall_s'].append(wall)
        if verbose:
            print(f'reference {cfg.scene} {h:4.1f} h: {report.short_steps:8d} short steps, '
                  f'{wall:7.1f} s, residual {residual:.2e} N', flush=True)
    data = {k: np.asarray(v) for k, v in out.items()}
    data['bloom'] = sim.bloom_positions.copy()
    data['config_key'] = np.asarray(_key(cfg, [], cap))
    os.makedirs(CACHE_DIR, exist_ok=True)
    tmp = path + f'.{os.getpid()}.tmp.npz'
    np.savez_compressed(tmp, **data)
    os.replace(tmp, path)
    return data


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
            'curl_deg': curl, 'residual_n': quasistatic.equilibrium_residual(sim)}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--scene', default='flower', choices=('pillar', 'flower'))
    parser.add_argument('--hours', type=float, default=None)
    parser.add_argument('--cap', type=int, default=None)
    args = parser.parse_args(argv)
    ref = load_or_compute(SimConfig(scene=args.scene), end_h=args.hours, cap=args.cap,
                          verbose=True)
    for h, r, n in zip(ref['hours'], ref['residual_n'], ref['short_steps']):
        print(f'{h:4.1f} h  {int(n):8d} short steps  residual {r:.2e} N')


if __name__ == '__main__':
    main()
