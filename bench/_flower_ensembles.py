"""The flower's speed against accuracy, measured on distributions (the flower part of bench/tradeoff.py; a module, not a benchmark).

The whole flower buckles from a five-fold symmetric saddle: one fade is one draw, and
its rest state says nothing about a setting's accuracy. So every setting fades the
flower over K seeds of its natural variation (``variation`` 2 %, :mod:`asagao_ros.ensemble`)
and is compared, as a distribution of what a user sees (the shape descriptors of
:mod:`asagao_ros.core.descriptors` at 1 h, 2.5 h and 5 h), with the reference ensemble:
the rest state of every long step to 1e-9 N (:mod:`reference`) on seeds 100 .. 100+K-1.

- Per descriptor and compare time: the Wasserstein-1 distance to the reference ensemble
  (in mm, degrees, aperture fraction or mJ) with its bootstrap 95 % interval, and the
  two-sample Kolmogorov-Smirnov p-value, Benjamini-Hochberg corrected across the
  descriptors of that time.
- The noise floor: the same distances between the reference ensemble and a second,
  independent reference ensemble on the settings' own seeds 0 .. K-1. A setting that
  equals the reference scores the floor, whatever its seeds.
- A setting cannot be told apart from the reference when no descriptor at any compare
  time has q < 0.05.
- Crossings and inverted cells: the most at any long step of any seed, and how many seeds
  had any.
- Per seed, paired with the second reference ensemble (same seed): the node-wise RMS
  distance at 5 h, which says whether one seed's rest state is tolerance-stable.
"""
import math
import statistics
from dataclasses import dataclass, field

import numpy as np

import _common  # noqa: F401  (the repository on sys.path)
import reference

from asagao_ros import ensemble, sweep  # noqa: E402
from asagao_ros.core.simulation import SimConfig  # noqa: E402

SEEDS = 30                      # the K for the flower
FEW_SEEDS = 12                  # dearer newton rows (verdict checked against K = 30)
REFERENCE_FIRST_SEED = 100      # the reference ensemble's seeds: 100 .. 100 + K - 1
Q_LEVEL = 0.05
# The descriptors a person looks at first: shown in the README's table.
KEY_DESCRIPTORS = (('aperture', 1.0, ''), ('diameter_m', 1e3, 'mm'),
                   ('height_m', 1e3, 'mm'), ('tip_curl_deg[4]', 1.0, 'deg'))


@dataclass
class FlowerSetting:
    """One row: SimConfig fields changed from the flower's defaults, over ``seeds`` seeds."""

    label: str
    knob: str
    overrides: dict = field(default_factory=dict)
    preset: str = ''
    seeds: int = SEEDS

    @property
    def solver(self):
        return self.overrides.get('solver', 'newton')


def _newton(label, tolerance_n, seeds=FEW_SEEDS, **more):
    return FlowerSetting(label, 'tolerance' if not more else next(iter(more)),
                         dict(solver='newton', residual_tolerance_n=tolerance_n,
                              max_short_steps=2000, **more), seeds=seeds)


def _dynamics(label, knob, seeds=SEEDS, **more):
    return FlowerSetting(label, knob, dict(solver='dynamics', **more), seeds=seeds)


# The paper's stability rule (delta_x 1e-6 m) on a flower with natural variation does not
# come to rest from the fifth long step on: its node-face contacts chatter and every long
# step runs to the 200,000-step cap (measured, seed 0: 80-106 s a long step, 531 s a
# fade). Its rows are capped at DYNAMICS_CAP short steps a long step, over DYNAMICS_SEEDS
# seeds, and say so; the knobs that only vary that method (tau, collision scope, the
# axis window) are measured on the pillar.
DYNAMICS_CAP = 20_000
DYNAMICS_SEEDS = 6


def settings(quick, preset_setting):
    """The flower's rows: the rest state (default) at four tolerances, 1 h long steps and
    D 10; the paper's dynamics (capped, see DYNAMICS_CAP); the presets."""
    default = SimConfig().residual_tolerance_n
    rows = [_newton('newton 1e-7 N (default)', default, seeds=SEEDS)]
    if quick:
        return rows + [_dynamics('dynamics, delta_x 1e-5 m', 'delta_x', delta_x_m=1e-5)]
    rows += [
        _newton('newton 1e-4 N', 1e-4), _newton('newton 1e-6 N', 1e-6),
        _newton('newton 1e-8 N', 1e-8),
        _newton('newton, 1 h long steps', default, long_step_h=1.0),
        _newton('newton, D 10', default, sections=10),
        _dynamics(f'dynamics (defaults), capped at {DYNAMICS_CAP:,}', 'baseline',
                  seeds=DYNAMICS_SEEDS, max_short_steps=DYNAMICS_CAP),
    ]
    for name in ('paper', 'accurate', 'fast', 'live'):
        s = preset_setting(name)
        overrides = dict(s.overrides)
        label = s.label
        seeds = FEW_SEEDS if overrides.get('solver', 'newton') == 'newton' else SEEDS
        if overrides.get('solver') == 'dynamics' and overrides.get('delta_x_m', 1e-6) < 1e-5:
            overrides['max_short_steps'] = DYNAMICS_CAP
            label += f', capped at {DYNAMICS_CAP:,}'
            seeds = DYNAMICS_SEEDS
        rows.append(FlowerSetting(label, 'preset', overrides, preset=name, seeds=seeds))
    return rows


def setting_config(setting):
    """The flower's SimConfig of ``setting``."""
    return SimConfig(scene='flower').replace(**setting.overrides)


def reference_config():
    """The reference's configuration (the flower's defaults at the reference's rule)."""
    return reference.reference_config(SimConfig(scene='flower'))


def _end(quick):
    return 1.0 if quick else None


def tasks(rows, quick):
    """All sweep tasks: the two reference ensembles (first) and every row's, as
    (name, tasks) pairs in that order."""
    ref_cfg = reference_config()
    count = 4 if quick else SEEDS
    end = _end(quick)
    ref_kw = dict(max_short_steps=reference.DEFAULT_CAP['flower'])
    out = [('reference', ensemble.tasks(
                ref_cfg, range(REFERENCE_FIRST_SEED, REFERENCE_FIRST_SEED + count),
                hours=ensemble.fade_hours(ref_cfg, end_h=end), label='reference', **ref_kw)),
           ('reference, seeds 0..', ensemble.tasks(
                ref_cfg, range(count), hours=ensemble.fade_hours(ref_cfg, end_h=end),
                label='reference 2', **ref_kw))]
    for row in rows:
        cfg = setting_config(row)
        seeds = range(min(row.seeds, count))
        out.append((row.label, ensemble.tasks(cfg, seeds, hours=ensemble.fade_hours(cfg, end_h=end),
                                              label=row.label)))
    return out


def run(rows, quick, executor, options):
    """Fade every ensemble (cached by content) and return {name: results with
    descriptors}, in the order of :func:`tasks`."""
    named = tasks(rows, quick)
    flat = [t for _, ts in named for t in ts]
    results, stats = sweep.run(flat, executor=executor, prefix='ensemble', **options)
    out, k = {}, 0
    for name, ts in named:
        part = results[k:k + len(ts)]
        k += len(ts)
        out[name] = ensemble.describe_results(ts[0].config, part)
    return out, stats


def _seed_rms_mm(a, b, hour):
    """Node-wise RMS distance [mm] at ``hour`` between two results of one seed (same
    resolution), or NaN."""
    def at(r):
        hours = np.asarray(r['hours'], float)
        k = np.flatnonzero(np.abs(hours - hour) < 1e-6)
        return r['positions'][int(k[0])] if k.size else None
    xa, xb = at(a), at(b)
    if xa is None or xb is None or xa.shape != xb.shape:
        return math.nan
    return float(np.sqrt(np.mean(np.sum((xa - xb) ** 2, axis=1)))) * 1e3


def compare_hours(quick):
    return (1.0,) if quick else ensemble.COMPARE_HOURS


def analyse(rows, fades, quick):
    """The ensemble rows: per setting its time, audit counts, per compare time the
    distances to the reference, and the verdict; the noise floor first."""
    ref = fades['reference']
    ref2 = fades['reference, seeds 0..']
    hours = compare_hours(quick)
    ref_samples = {h: ensemble.samples(ref, h) for h in hours}
    named = [('noise floor: reference, other seeds', None, ref2)] + \
        [(r.label, r, fades[r.label]) for r in rows]

    def min_q(good):
        worst, per_hour = 1.0, {}
        for h in hours:
            dist = ensemble.compare(ensemble.samples(good, h), ref_samples[h])
            per_hour[h] = {d.name: d.as_dict() for d in dist}
            if dist:
                worst = min(worst, min(d.q for d in dist))
        return worst, per_hour

    out = []
    for label, row, results in named:
        good = [r for r in results if 'error' not in r]
        errors = [str(r['error']) for r in results if 'error' in r]
        worst_q, per_hour = min_q(good)
        # Does a smaller ensemble give the same verdict? The first FEW_SEEDS seeds alone.
        few_q = min_q(good[:FEW_SEEDS])[0] if len(good) > FEW_SEEDS else math.nan
        walls = [float(np.median(r['walls_s'])) for r in good]
        rms = []  # results and ref2 are both in seed order 0, 1, ...
        for r, seed in zip(results, range(len(results))):
            if 'error' in r or seed >= len(ref2) or 'error' in ref2[seed]:
                continue
            rms.append(_seed_rms_mm(r, ref2[seed], max(hours)))
        out.append({
            'label': label, 'preset': row.preset if row else '',
            'solver': row.solver if row else 'newton',
            'knob': row.knob if row else 'floor',
            'seeds': len(good), 'errors': errors,
            'wall_s': statistics.median(walls) if walls else math.nan,
            'wall_lo_s': float(np.quantile(walls, 0.16)) if walls else math.nan,
            'wall_hi_s': float(np.quantile(walls, 0.84)) if walls else math.nan,
            'steps': statistics.median(int(np.sum(r['short_steps'])) for r in good) if good else 0,
            'crossings_max': max((int(np.max(r['self_intersections'])) for r in good), default=0),
            'crossing_seeds': sum(int(np.max(r['self_intersections']) > 0) for r in good),
            'inverted_max': max((int(np.max(r['inverted_cells'])) for r in good), default=0),
            'inverted_seeds': sum(int(np.max(r['inverted_cells']) > 0) for r in good),
            'at_rest': sum(int(np.all(r['settled'])) for r in good),
            'distances': per_hour, 'min_q': worst_q,
            'told_apart': worst_q < Q_LEVEL, 'min_q_few': few_q,
            'seed_rms_mm': float(np.median(rms)) if rms and row is not None
            and row.overrides.get('sections', 20) == 20 else math.nan,
        })
    return out


def _fmt(value, digits=3):
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return '-'
    if value == 0:
        return '0'
    if abs(value) >= 100:
        return f'{value:.0f}'
    if abs(value) < 1e-2:
        return f'{value:.1e}'
    return f'{value:.{digits}g}'


def _key(row, hour, name, scale):
    d = row['distances'].get(hour, {}).get(name)
    if d is None:
        return '-'
    return f"{_fmt(d['w1'] * scale, 2)} [{_fmt(d['low'] * scale, 2)}, {_fmt(d['high'] * scale, 2)}]"


def verdict(row):
    if row['knob'] == 'floor':
        return 'the floor'
    return '**told apart**' if row['told_apart'] else 'not told apart'


def summary_table(rows, hour):
    """The README's table: time, audit, the key descriptors' W1 at ``hour`` and the verdict."""
    lines = ['| setting | seeds | wall s, median [16-84 %] | crossings / inverted (seeds) | '
             + ' | '.join(f'W1 {n.split("[")[0].replace("_m", "").replace("_deg", "")}'
                          + (f' {u}' if u else '') + (' (most curled)' if '[4]' in n else '')
                          for n, _, u in KEY_DESCRIPTORS)
             + ' | min q | verdict |',
             '|---|---:|---:|---:|' + '---:|' * len(KEY_DESCRIPTORS) + '---:|---|']
    for r in rows:
        label = f"**{r['label']}**" if r['preset'] else r['label']
        audit = (f"{r['crossings_max']} / {r['inverted_max']} "
                 f"({r['crossing_seeds']} / {r['inverted_seeds']})")
        wall = '-' if r['knob'] == 'floor' else \
            f"{_fmt(r['wall_s'])} [{_fmt(r['wall_lo_s'])}-{_fmt(r['wall_hi_s'])}]"
        lines.append(f"| {label} | {r['seeds']} | {wall} | {audit} | "
                     + ' | '.join(_key(r, hour, n, s) for n, s, _ in KEY_DESCRIPTORS)
                     + f" | {_fmt(r['min_q'], 2)} | {verdict(r)} |")
    return lines


README_ROWS = ('noise floor', 'newton 1e-7 N (default)', 'newton 1e-4 N', 'newton 1e-6 N',
               'newton 1e-8 N', 'newton, 1 h long steps', 'newton, D 10',
               'dynamics', 'preset paper', 'preset fast', 'preset live')


def readme_table(rows, quick):
    """The README's compact table at the last compare time: the rows a user picks from,
    W1 without intervals (msg_docs/tradeoff.md has them)."""
    hour = max(compare_hours(quick))
    lines = [f'| flower, {hour:g} h, over seeds | seeds | wall s (median) | Newton its / '
             'short steps | crossings / inverted | W1 aperture | W1 diameter mm | W1 height '
             'mm | W1 top curl deg | verdict |',
             '|---|---:|---:|---:|---:|---:|---:|---:|---:|---|']
    for r in rows:
        if not any(r['label'].startswith(k) for k in README_ROWS):
            continue
        cells = []
        for name, scale, _ in KEY_DESCRIPTORS:
            d = r['distances'].get(hour, {}).get(name)
            cells.append('-' if d is None else _fmt(d['w1'] * scale, 2))
        wall = '-' if r['knob'] == 'floor' else _fmt(r['wall_s'])
        # A setting whose petal passes through itself says so in words, not only in counts.
        label = r['label'] + (' (passes through itself)' if r['crossings_max'] else '')
        lines.append(f"| {label} | {r['seeds']} | {wall} | {_fmt(r['steps'])} | "
                     f"{r['crossings_max']} / "
                     f"{r['inverted_max']} | " + ' | '.join(cells) + f' | {verdict(r)} |')
    return lines


def markdown(rows, quick):
    """The flower's section of msg_docs/tradeoff.md."""
    hours = compare_hours(quick)
    last = max(hours)
    lines = ['## flower: distributions over seeds', '',
             f'Each row fades the flower over its seeds (the natural variation, 2 %) and '
             f'is compared with the reference ensemble ({SEEDS if not quick else 4} seeds '
             f'from {REFERENCE_FIRST_SEED}, every long step at rest to 1e-9 N) as '
             'distributions of the shape descriptors (msg_docs/asagao_sim.md): W1 is the '
             'Wasserstein-1 distance with its bootstrap 95 % interval; min q the smallest '
             'Benjamini-Hochberg corrected two-sample Kolmogorov-Smirnov p-value over all '
             f'descriptors at {", ".join(f"{h:g} h" for h in hours)}; a setting is told apart '
             f'from the reference when min q < {Q_LEVEL}. The first row is the noise floor: '
             'a second reference ensemble on the seeds the settings use. Crossings and '
             'inverted cells: the most at any long step of any seed, and (in brackets) '
             'how many seeds had any. `seed RMS`: per seed, the node-wise RMS distance at '
             f'{last:g} h to the same seed\'s reference (the median over the seeds): how far '
             'the setting moves one flower, which the distributions do not need to be small. '
             'The rows\' fades ran one after another in one sweep on a shared machine whose '
             'load changed over it, so wall times of different rows are not side by side; '
             'the Newton iterations (or short steps) are the cost without the load.',
             '', f'### at {last:g} h', '']
    lines += summary_table(rows, last)
    lines += ['', '| setting | solver | Newton its / short steps (median) | at rest (seeds) '
              '| seed RMS mm |', '|---|---|---:|---:|---:|']
    for r in rows:
        lines.append(f"| {r['label']} | {r['solver']} | {_fmt(r['steps'])} | "
                     f"{r['at_rest']}/{r['seeds']} | {_fmt(r['seed_rms_mm'])} |")
    checked = [r for r in rows if r['knob'] != 'floor' and math.isfinite(r['min_q_few'])]
    if checked:
        same = [r for r in checked if (r['min_q_few'] < Q_LEVEL) == r['told_apart']]
        lines += ['', f'Fewer seeds: the rows of {SEEDS} seeds judged on their first '
                  f'{FEW_SEEDS} seeds alone get the same verdict in {len(same)} of '
                  f'{len(checked)} (' + '; '.join(
                      f"{r['label']}: min q {_fmt(r['min_q_few'], 2)}" for r in checked)
                  + f'), which is why the dearer newton rows run {FEW_SEEDS} seeds.']
    for h in hours:
        if h == last:
            continue
        lines += ['', f'### at {h:g} h', '']
        lines += summary_table(rows, h)
    names = sorted({n for r in rows for h in hours for n in r['distances'].get(h, {})})
    lines += ['', f'### every descriptor at {last:g} h: W1 (q)', '',
              '| setting | ' + ' | '.join(names) + ' |',
              '|---|' + '---:|' * len(names)]
    for r in rows:
        cells = []
        for n in names:
            d = r['distances'].get(last, {}).get(n)
            cells.append('-' if d is None else f"{_fmt(d['w1'], 2)} ({_fmt(d['q'], 2)})")
        lines.append(f"| {r['label']} | " + ' | '.join(cells) + ' |')
    errors = [(r['label'], e) for r in rows for e in r['errors']]
    if errors:
        lines += ['', 'Seeds that failed: ' + '; '.join(f'{l}: {e}' for l, e in errors[:5])]
    lines.append('')
    return '\n'.join(lines)


def plot_panel(ax, rows, quick):
    """Wall time against the W1 of the mouth aperture (what a user sees first: how open
    the faded flower is) at the last compare time, with its interval; the noise floor as
    a band."""
    hour = max(compare_hours(quick))
    name = 'aperture'
    floor = next((r for r in rows if r['knob'] == 'floor'), None)
    if floor is not None and name in floor['distances'].get(hour, {}):
        d = floor['distances'][hour][name]
        ax.axhspan(d['low'], d['high'], color='0.85', zorder=0, label='noise floor (95 %)')
        ax.axhline(d['w1'], color='0.5', lw=0.8, zorder=1)
    for r in rows:
        d = r['distances'].get(hour, {}).get(name)
        if r['knob'] == 'floor' or d is None or not math.isfinite(r['wall_s']):
            continue
        color = 'tab:red' if r['preset'] else ('tab:purple' if r['solver'] == 'newton'
                                               else 'tab:blue')
        marker = '^' if r['solver'] == 'newton' else 'o'
        y = max(d['w1'], 1e-3)
        ax.errorbar(r['wall_s'], y, yerr=[[y - max(d['low'], 1e-3)], [max(d['high'] - y, 0)]],
                    fmt=marker, color=color, ms=5, capsize=2, zorder=3,
                    mfc='white' if r['told_apart'] else color)
        ax.annotate(r['label'], (r['wall_s'], y), fontsize=7, xytext=(4, 3),
                    textcoords='offset points')
    ax.set_xscale('log')
    ax.set_yscale('log')
    ax.set_xlabel('wall time of one fade, median over seeds [s]')
    ax.set_ylabel(f'W1 of the mouth aperture at {hour:g} h [-]')
    ax.set_title('flower over seeds: triangles newton, circles dynamics, red presets; '
                 'hollow = told apart from the reference', fontsize=8)
    ax.grid(True, which='both', alpha=0.3)
    ax.legend(fontsize=7, loc='upper right')
