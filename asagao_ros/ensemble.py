"""Ensembles: one setting faded over K seeds of its natural variation, and two ensembles
compared as distributions; no ROS here.

The flower buckles from a symmetric saddle, so one fade is one draw: which petal rolls
where is decided by the seeded imperfection (:mod:`asagao_ros.core.scene.variation`). A setting
is therefore judged by the distribution of what a user sees (the shape descriptors of
:mod:`asagao_ros.core.descriptors`) over seeds, never by one rest state:

- :func:`run` fades one configuration for ``seeds`` through the sweep executor
  (:mod:`asagao_ros.sweep`: local processes or a Dask cluster, cached by content) and
  returns each seed's result with its descriptors per long step;
- :func:`compare` gives, per descriptor, the Wasserstein-1 distance between two
  ensembles (in the descriptor's unit) with a bootstrap 95 % interval, and the two-sample
  Kolmogorov-Smirnov p-value, Benjamini-Hochberg corrected across the descriptors (the
  test E3SM uses for its climate ensembles).

A distance means something only against the noise floor: the same distance between two
independent ensembles of the reference itself (other seeds, same setting).

    python -m asagao_ros.ensemble --params-file params/flower.yaml --seeds 30 --workers 2
"""
import argparse
import dataclasses
import json
import math
import sys

import numpy as np

from . import sweep

# Plant times [h] at which ensembles are compared (the 1 h, 2.5 h and 5 h).
COMPARE_HOURS = (1.0, 2.5, 5.0)
BOOTSTRAP_SAMPLES = 1000
LEVEL = 0.95


def seed_configs(config, seeds):
    """``config`` once per seed of ``seeds``, each with its own natural variation."""
    return [config.replace(seed=int(s)) for s in seeds]


def fade_hours(config, compare_hours=COMPARE_HOURS, end_h=None):
    """The long steps [h] of a fade of ``config``: its own grid (every ``long_step_h``)
    with the compare times added where the grid misses them (a 1 h grid gets a step to
    2.5 h), so every ensemble has a state at each compare time."""
    end = config.fade_duration_h if end_h is None else end_h
    grid = set(round(h, 9) for h in sweep.plant_hours(config, end))
    grid |= {round(h, 9) for h in compare_hours if 0 < h <= end}
    return tuple(sorted(grid))


def tasks(config, seeds, *, hours=None, label='', **task_kw):
    """The sweep tasks of an ensemble: one :class:`asagao_ros.sweep.FadeTask` per seed of
    ``seeds`` (``hours`` default :func:`fade_hours`; ``task_kw`` the task's other fields,
    e.g. ``max_short_steps``, ``repeats``)."""
    hours = fade_hours(config) if hours is None else tuple(hours)
    return [sweep.FadeTask(cfg, hours, label=f'{label} seed {cfg.seed}'.strip(), **task_kw)
            for cfg in seed_configs(config, seeds)]


def describe_results(config, results):
    """Add ``descriptors`` (a list per long step of the descriptor dict of
    :func:`asagao_ros.core.descriptors.describe`) to each sweep result of ``config``'s
    ensemble. The descriptors read the stored positions, so they need no refade."""
    from .core import descriptors
    from .core.simulation import Simulation
    # The descriptors read geometry and topology only, which no seed changes; build the
    # model once, without variation, for its topology.
    model = Simulation(config.replace(variation=0.0)).model
    for result in results:
        if 'error' in result:
            continue
        energies = result.get('energy_j', [math.nan] * len(result['hours']))
        result['descriptors'] = [
            dict(descriptors.describe(model, x), energy_j=float(e))
            for x, e in zip(result['positions'], energies)]
    return results


def run(config, seeds, *, hours=None, label='', task_kw=None, **sweep_kw):
    """Fade ``config`` for every seed of ``seeds`` (through :func:`asagao_ros.sweep.run`;
    ``sweep_kw`` its executor and cache options, ``task_kw`` the tasks' fields) and return
    the results in seed order, each with its ``descriptors`` per long step
    (:func:`describe_results`), and the sweep's stats."""
    results, stats = sweep.run(tasks(config, seeds, hours=hours, label=label,
                                     **(task_kw or {})), **sweep_kw)
    return describe_results(config, results), stats


# ----------------------------------------------------------------------------------------
# The ensemble as samples, and two ensembles compared
# ----------------------------------------------------------------------------------------

def scalar_descriptors(descriptor):
    """A descriptor dict flattened to scalars: a list value becomes one entry per rank
    (``tip_curl_deg[0]`` the least curled petal) or per height (``radius_profile_m[2]``);
    NaN entries (nothing at that height) are kept and left out by :func:`compare`."""
    out = {}
    for name, value in descriptor.items():
        if isinstance(value, (list, tuple, np.ndarray)):
            for i, v in enumerate(np.asarray(value, float).ravel()):
                out[f'{name}[{i}]'] = float(v)
        elif isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool):
            out[name] = float(value)
    return out


def samples(results, hour):
    """{descriptor: array over the seeds} at plant time ``hour`` [h] of an ensemble's
    results (seeds that failed or have no state at ``hour`` are left out)."""
    rows = []
    for result in results:
        if 'error' in result:
            continue
        hours = np.asarray(result['hours'], float)
        k = np.flatnonzero(np.abs(hours - hour) < 1e-6)
        if k.size:
            rows.append(scalar_descriptors(result['descriptors'][int(k[0])]))
    names = sorted(set().union(*rows)) if rows else []
    return {n: np.array([r.get(n, math.nan) for r in rows]) for n in names}


def wasserstein1(a, b):
    """The Wasserstein-1 (earth mover's) distance between the samples ``a`` and ``b``, in
    their unit: the area between their empirical distribution functions."""
    from scipy.stats import wasserstein_distance
    return float(wasserstein_distance(a, b))


def bootstrap_interval(a, b, statistic, *, samples_count=BOOTSTRAP_SAMPLES, level=LEVEL,
                       rng=None):
    """The percentile bootstrap ``level`` interval of ``statistic(a, b)``, each sample
    resampled with replacement on its own; ``rng`` a seed or Generator (default 0, so a
    rerun gives the same interval)."""
    rng = np.random.default_rng(0 if rng is None else rng)
    values = np.empty(samples_count)
    for i in range(samples_count):
        values[i] = statistic(rng.choice(a, a.size), rng.choice(b, b.size))
    tail = (1.0 - level) / 2.0
    return float(np.quantile(values, tail)), float(np.quantile(values, 1.0 - tail))


def ks_pvalue(a, b):
    """The two-sample Kolmogorov-Smirnov test's p-value for ``a`` and ``b`` coming from one
    distribution (exact for these small samples)."""
    from scipy.stats import ks_2samp
    return float(ks_2samp(a, b).pvalue)


def benjamini_hochberg(pvalues):
    """Benjamini-Hochberg adjusted p-values (the false discovery rate's q-values) of
    ``pvalues``, in their order; NaN stays NaN and is not counted."""
    p = np.asarray(pvalues, float)
    out = np.full(p.shape, math.nan)
    ok = np.flatnonzero(np.isfinite(p))
    if ok.size == 0:
        return out
    order = ok[np.argsort(p[ok])]
    m = order.size
    scaled = p[order] * m / np.arange(1, m + 1)
    # The step-up rule: each q is the smallest scaled p at or above its rank.
    q = np.minimum.accumulate(scaled[::-1])[::-1]
    out[order] = np.minimum(q, 1.0)
    return out


@dataclasses.dataclass(frozen=True)
class Distance:
    """One descriptor of two ensembles: W1 distance with its bootstrap interval (in the
    descriptor's unit), the KS p-value and its BH-corrected q-value, the sample sizes."""

    name: str
    w1: float
    low: float
    high: float
    p: float
    q: float
    n_a: int
    n_b: int

    def as_dict(self):
        """JSON-ready fields."""
        return dataclasses.asdict(self)


def compare(a, b, *, rng=0, names=None):
    """Per descriptor of ``names`` (default: those of both ``a`` and ``b``, dicts of
    :func:`samples`), the :class:`Distance` between the two ensembles, BH-corrected over
    the descriptors compared. Non-finite values are left out; a descriptor with fewer
    than 2 finite values in either, or one and the same constant in both, is skipped."""
    names = sorted(set(a) & set(b)) if names is None else names
    rows, pvalues = [], []
    for i, name in enumerate(names):
        x = a[name][np.isfinite(a[name])]
        y = b[name][np.isfinite(b[name])]
        if x.size < 2 or y.size < 2:
            continue
        if np.ptp(x) == 0 and np.ptp(y) == 0 and x[0] == y[0]:
            continue  # one constant in both (the mouth's radius, r(z) above the flower)
        low, high = bootstrap_interval(x, y, wasserstein1, rng=rng + i)
        rows.append([name, wasserstein1(x, y), low, high, ks_pvalue(x, y), x.size, y.size])
        pvalues.append(rows[-1][4])
    q = benjamini_hochberg(pvalues)
    return [Distance(n, w, lo, hi, p, float(qq), na, nb)
            for (n, w, lo, hi, p, na, nb), qq in zip(rows, q)]


def summary(values):
    """Median and spread of one descriptor's samples: (median, 16th, 84th percentile)."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return math.nan, math.nan, math.nan
    return tuple(float(x) for x in np.quantile(v, (0.5, 0.16, 0.84)))


# ----------------------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------------------

def build_parser():
    """The command line of ``python -m asagao_ros.ensemble``."""
    parser = argparse.ArgumentParser(
        prog='python -m asagao_ros.ensemble',
        description='Fade one setting over K seeds of its natural variation and print the '
                    'distribution of every shape descriptor at 1, 2.5 and 5 h.')
    parser.add_argument('--params-file', help='ROS 2 parameter file of the setting '
                        '(default: the built-in defaults, the whole flower)')
    parser.add_argument('--seeds', type=int, default=30, help='ensemble size K (default 30)')
    parser.add_argument('--first-seed', type=int, default=0, help='seeds first .. first+K-1')
    parser.add_argument('--param', action='append', default=[], metavar='NAME:=VALUE',
                        help='override one parameter, e.g. --param residual_tolerance_n:=1e-6')
    parser.add_argument('--workers', type=int, help='local worker processes (default: one '
                        'per core; 1: serially here)')
    parser.add_argument('--scheduler', help='tcp://HOST:PORT of a Dask scheduler')
    parser.add_argument('--cache-dir', help='sweep cache folder (default bench/.cache/sweep)')
    parser.add_argument('--json', help='write every seed\'s descriptors to this file')
    return parser


def config_of(params_file, overrides=()):
    """The SimConfig of a params file (or the defaults) with ``NAME:=VALUE`` overrides,
    checked as the node checks them: a bad key or value raises ValueError naming it."""
    import yaml
    from .core import parameters
    from .render import load_params
    values = load_params(params_file) if params_file else {}
    specs = {s.name: s for s in parameters.PARAMETERS}
    for text in overrides:
        name, sep, raw = text.partition(':=')
        if not sep:
            raise ValueError(f'--param {text!r}: expected NAME:=VALUE')
        if name not in specs:
            raise ValueError(f'--param {name!r}: no such parameter')
        value = yaml.safe_load(raw)
        if isinstance(value, str) and specs[name].type == parameters.DOUBLE:
            try:
                value = float(value)  # YAML 1.1 reads 1e-6 (no dot) as a string
            except ValueError:
                pass
        if specs[name].type == parameters.DOUBLE and isinstance(value, int):
            value = float(value)
        reason = parameters.check_value(specs[name], value)
        if reason:
            raise ValueError(reason)
        values[name] = value
    cfg = parameters.config_from_values(values)
    parameters.check_config(cfg)
    return cfg


def main(argv=None):
    """Run the command line; returns the exit status."""
    args = build_parser().parse_args(argv)
    if args.seeds < 1:
        print('ensemble: error: --seeds must be >= 1', file=sys.stderr)
        return 2
    try:
        cfg = config_of(args.params_file, args.param)
    except (OSError, ValueError, KeyError) as err:
        print(f'ensemble: error: {err}', file=sys.stderr)
        return 2
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    results, stats = run(cfg, seeds, workers=args.workers, scheduler=args.scheduler,
                         cache_dir=args.cache_dir, label='ensemble')
    failed = [r['error'].item() for r in results if 'error' in r]
    if failed:
        print(f'ensemble: {len(failed)} seeds failed, first: {failed[0]}', file=sys.stderr)
    walls = [float(np.median(r['walls_s'])) for r in results if 'error' not in r]
    print(f'{len(walls)} seeds, wall s per fade: median {np.median(walls):.3g} '
          f'(16-84 %: {np.quantile(walls, 0.16):.3g}-{np.quantile(walls, 0.84):.3g}); {stats}')
    for hour in COMPARE_HOURS:
        print(f'at {hour:g} h: descriptor  median  [16 %, 84 %]')
        for name, values in samples(results, hour).items():
            med, lo, hi = summary(values)
            print(f'  {name:24s} {med:11.4g}  [{lo:.4g}, {hi:.4g}]')
    if args.json:
        with open(args.json, 'w', encoding='utf-8') as f:
            json.dump({'config': dataclasses.asdict(cfg), 'seeds': list(seeds),
                       'wall_s': walls,
                       'descriptors': [r.get('descriptors') for r in results],
                       'hours': [np.asarray(r['hours']).tolist() for r in results
                                 if 'error' not in r]}, f, default=float)
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
