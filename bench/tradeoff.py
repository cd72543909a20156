"""Speed against accuracy: every speed knob of the core, measured on the pillar node by
node and on the flower as distributions over seeds, as a table and a plot.

    python bench/tradeoff.py [--quick [--write]] [--repeats 3] [--json] [--no-write]
                             [--scenes pillar,flower] [--workers N | --scheduler tcp://HOST:PORT]

The pillar (no symmetry, variation 0) converges: each setting fades it (gamma_i 0.7,
gamma_o 0.05) from the bloom for 5 h (``--quick``: 1.5 h) and is compared, long step by
long step, with the reference of :mod:`reference` (the rest state of every long step to a
1e-9 N residual, cached under ``bench/.cache``): RMS and largest node distance [mm], tip
curl difference [deg], the largest residual force [N], the worst over the fade. Wall
time is the stepping only, the median of ``--repeats`` runs for settings under 5 s.

The whole flower buckles from its symmetric saddle, so each of its settings is an
ensemble over seeds of the natural variation, compared with a reference ensemble as
distributions of the shape descriptors, against the noise floor of two reference
ensembles (:mod:`_flower_ensembles`; ``--quick``: 4 seeds to 1 h). Knobs: the solver
(newton / dynamics), the residual tolerance, the long step, tau, delta_x, resolution D,
collision scope (none / tips_first / all), the paper's axis window against the grid, the
fixed lower half (pillar), and the presets of ``params/``. Scene costs: a garden of N
flowers and resolution D, per long step.

Every fade runs through :mod:`asagao_ros.sweep`: a LocalCluster with one worker per core
by default (each fade timed in one single-threaded worker), cached by content, so a rerun
only fades what changed. The scene costs are timed here, serially.

Writes ``msg_docs/tradeoff.md`` (the tables) and ``msg_docs/img/tradeoff.png`` unless
``--no-write``; a ``--quick`` run writes them into ``build/bench-quick/`` instead, unless
``--write``.
"""
import argparse
import dataclasses
import json
import os
import statistics
import sys
import time
from dataclasses import dataclass, field

import numpy as np

import _common
import _flower_ensembles as flower_ensembles
import reference

from asagao_ros import sweep  # noqa: E402
from asagao_ros.core.simulation import SimConfig, Simulation  # noqa: E402

REPO = _common.REPO
TABLE_NAME = 'tradeoff.md'
PLOT_NAME = os.path.join('img', 'tradeoff.png')
PRESETS = ('paper', 'accurate', 'fast', 'live')
# Settings slower than this are timed once (the full sweep stays under 10 minutes).
REPEAT_BELOW_S = 5.0


@dataclass
class Setting:
    """One row: a scene and the SimConfig fields that change from its defaults."""

    scene: str
    label: str
    knob: str
    overrides: dict = field(default_factory=dict)
    preset: str = ''

    @property
    def solver(self):
        return self.overrides.get('solver', 'dynamics')


def newton(scene, label, residual_n):
    """A rest-state setting (the default solver): a long step ends below residual_n [N]."""
    return Setting(scene, label, 'tolerance',
                   dict(solver='newton', residual_tolerance_n=residual_n, max_short_steps=2000))


def _tolerance(newtons):
    """1e-07 -> '1e-7': a row's tolerance as the table writes it."""
    mantissa, exponent = f'{newtons:.0e}'.split('e')
    return f'{mantissa}e{int(exponent)}'


def settings(quick):
    """The sweep. The rest-state solver (the default) at four tolerances; then the
    paper's dynamics, every row changing one knob from its defaults (tau 0.4 ms,
    delta_x 1e-6 m, D 20, collision 'all' on the grid, lower half fixed)."""
    rows = []
    for scene in ('pillar',):
        s = scene
        default = SimConfig().residual_tolerance_n
        rows.append(newton(s, f'newton {_tolerance(default)} N (default)', default))
        looser = (1e-4,) if quick else (1e-4, 1e-5, 1e-6)
        rows += [newton(s, f'newton {_tolerance(t)} N', t) for t in looser if t != default]
        rows += [
            Setting(s, 'dynamics (defaults)', 'baseline'),
            Setting(s, 'delta_x 1e-5 m', 'delta_x', dict(delta_x_m=1e-5)),
            Setting(s, 'delta_x 1e-7 m', 'delta_x', dict(delta_x_m=1e-7, max_short_steps=40000)),
        ]
        if quick:
            continue
        rows += [
            Setting(s, 'tau 0.2 ms', 'tau', dict(tau_s=2e-4)),
            Setting(s, 'tau 0.5 ms', 'tau', dict(tau_s=5e-4)),
            Setting(s, 'collision none', 'collision', dict(collision_scope='none')),
            Setting(s, 'collision tips_first', 'collision', dict(collision_scope='tips_first')),
            Setting(s, 'axis window (paper)', 'axis_window', dict(axis_window=True)),
            Setting(s, 'D 10', 'resolution', dict(sections=10)),
        ]
        if scene == 'pillar':
            # The flower's free lower half is its tube: measured on the pillar only, so
            # the sweep stays under 10 minutes.
            rows += [Setting(s, 'lower half free', 'fix_lower_half', dict(fix_lower_half=False)),
                     Setting(s, 'delta_x 1e-8 m', 'delta_x',
                             dict(delta_x_m=1e-8, max_short_steps=200000)),
                     Setting(s, 'D 40', 'resolution', dict(sections=40))]
    return rows


def preset_values(name):
    """{key: value} of params/<name>.yaml."""
    return _common.preset_values(name)


def preset_setting(name):
    values = preset_values(name)
    fields = {f.name for f in dataclasses.fields(SimConfig)}
    overrides = {k: v for k, v in values.items() if k in fields and k != 'scene'}
    scene = values.get('scene', 'flower')
    return Setting(scene, f'preset {name}', 'preset', overrides, preset=name)


def base_config(scene):
    # The sweep measures the paper's dynamics and its knobs: named, not the SimConfig
    # default (which becomes the Newton rest state). The pillar has no symmetry for a
    # natural variation to break (params/pillar.yaml): it converges node by node.
    return SimConfig(scene=scene, solver='dynamics', variation=0.0)


def setting_task(setting, end_h, repeats):
    """The sweep task of one setting: its fade to ``end_h``, timed ``repeats`` times if
    one fade takes under REPEAT_BELOW_S."""
    cfg = base_config(setting.scene).replace(**setting.overrides)
    return sweep.FadeTask(cfg, reference.plant_hours(cfg, end_h), repeats=repeats,
                          repeat_below_s=REPEAT_BELOW_S,
                          label=f'{setting.scene} {setting.label}')


def measure(setting, result, refs):
    """The row of one setting from its fade (a sweep result): time (median of the
    repeats) and error against the reference, the worst over the long steps."""
    if 'error' in result:
        raise RuntimeError(f'{setting.scene} {setting.label}: {result["error"]}')
    cfg = base_config(setting.scene).replace(**setting.overrides)
    sim = Simulation(cfg)
    ref_sim, ref = refs[setting.scene]
    nodes = reference.comparable_nodes(sim.topology, ref_sim.topology)
    errors = []
    for k, x in enumerate(result['positions']):
        sim.positions[:] = x
        sim.plant_time_h = float(ref['hours'][k])
        sim.update_rest_lengths()
        errors.append(reference.step_error(sim, ref, k, nodes))
    worst = {key: max(e[key] for e in errors) for key in errors[0]}
    if setting.solver == 'newton':
        # Its own residual (springs, gravity, contact and cell barriers), not the
        # paper's forces with the penalty contacts of step_error.
        worst['residual_n'] = float(np.max(result['residual_n']))
    walls = [float(w) for w in result['walls_s']]
    return {
        'scene': setting.scene, 'label': setting.label, 'knob': setting.knob,
        'preset': setting.preset, 'solver': setting.solver,
        'wall_s': statistics.median(walls), 'walls_s': walls,
        'steps': int(np.sum(result['short_steps'])),
        'worst_step_s': statistics.median(float(w) for w in result['worst_step_s']),
        'long_steps': int(result['hours'].size), 'converged': int(np.sum(result['settled'])),
        'penetrations_end': int(result['penetrations'][-1]),
        'crossings_max': int(np.max(result['self_intersections'])),
        'inverted_max': int(np.max(result['inverted_cells'])), **worst,
        'per_step': errors,
    }


def scene_costs(quick):
    """Wall time [s] of one long step (the first) per scene: the flower at D 10/20/40 and
    gardens of N flowers (each its own Simulation; dynamics, defaults)."""
    from asagao_ros.core.garden import Garden
    rows = []
    for sections in ((10, 20) if quick else (10, 20, 40)):
        sim = Simulation(base_config('flower').replace(sections=sections))
        start = time.perf_counter()
        rep = sim.long_step()
        rows.append({'scene': f'flower D {sections}', 'nodes': sim.topology.node_count,
                     'free_nodes': int(sim.free_nodes.shape[0]),
                     'wall_s': time.perf_counter() - start, 'short_steps': rep.short_steps})
    for count in ((1, 2) if quick else (1, 2, 4)):
        positions = [(0.1 * k, 0.0, 0.0) for k in range(count)]
        garden = Garden(base_config('flower'), positions)
        start = time.perf_counter()
        garden.long_step()
        rows.append({'scene': f'garden of {count}', 'nodes': garden.node_count,
                     'free_nodes': garden.free_node_count,
                     'wall_s': time.perf_counter() - start,
                     'short_steps': sum(r.short_steps for r in garden.last_reports)})
    return rows


def warm_up():
    """Compile every kernel before anything is timed."""
    for scene in ('pillar',):
        sim = Simulation(base_config(scene))
        sim.long_step(max_short_steps=50)
        sim = Simulation(base_config(scene).replace(collision_scope='tips_first',
                                                    axis_window=True))
        sim.long_step(max_short_steps=50)


def _fmt(value, digits=3):
    if value == 0:
        return '0'
    if abs(value) >= 100 or abs(value) < 1e-2:
        return f'{value:.2g}' if abs(value) < 1e-2 else f'{value:.0f}'
    return f'{value:.{digits}g}'


def markdown(results, costs, meta, flower=()):
    lines = [
        '# Speed against accuracy',
        '',
        '<!-- generated by bench/tradeoff.py; do not edit -->',
        '',
        f"Generated by `python bench/tradeoff.py{' --quick' if meta['quick'] else ''}` "
        f"({meta['cpu']}; 2 cores shared with other work, so times are upper bounds; "
        f"{meta['where']}; load average {meta['load_1min']:.1f} at the start). Every fade "
        'has gamma_i 0.7 and gamma_o 0.05 from the bloom. Time: the stepping only (not '
        'the bloom, not the measures), each fade in one single-threaded process.',
        '',
        'The pillar converges: each row is one fade, compared node by node with its '
        'reference. The whole flower buckles from a symmetric saddle, so one fade is one '
        'draw: each row is an ensemble over seeds of the natural variation, compared as '
        'distributions of what a user sees with a reference ensemble, against the noise '
        'floor of two reference ensembles.',
        '',
    ]
    for scene in meta['reference']:
        lines += [f'## {scene}: node by node', '',
                  f'The rest-state solver (`newton`, the default) at four force tolerances, '
                  'then the paper\'s dynamics with one knob changed from its defaults (tau '
                  '0.4 ms, delta_x 1e-6 m, D 20, collision `all` on the grid, lower half '
                  f"fixed), to {meta['end_h']}. Error: against the reference (the rest state "
                  'of every long step to a 1e-9 N residual; `bench/reference.py`), the worst '
                  'over the long steps of the RMS and the largest node distance, the tip '
                  'curl difference and the largest residual force (newton: its own, springs, '
                  'gravity, contact and cell barriers; dynamics: springs, gravity, resting '
                  f'contacts). The median of {meta["repeats"]} runs for rows under '
                  f'{REPEAT_BELOW_S:g} s, one run above. `worst long step`: the slowest long '
                  'step. `steps`: Newton iterations or short steps; `rest`: long steps that '
                  'settled (dynamics, by delta_x) or reached the residual (newton); `pen`: '
                  'nodes inside the petal at the end; `crossings`: the most exact '
                  'edge-through-triangle self-intersections of any long step; `inv`: the '
                  'most inverted cells of any long step.', '']
        ref = meta['reference'][scene]
        lines += [f"Reference: {ref['short_steps']} Newton iterations in all; its residual "
                  f"per long step {', '.join(_fmt(r) for r in ref['residual_n'])} N.", '',
                  '| setting | solver | wall s | worst long step s | steps | rest | RMS mm '
                  '| max mm | curl deg | residual N | pen | crossings | inv |',
                  '|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|']
        for r in results:
            if r['scene'] != scene:
                continue
            label = f"**{r['label']}**" if r['preset'] else r['label']
            lines.append(
                f"| {label} | {r['solver']} | {_fmt(r['wall_s'])} | "
                f"{_fmt(r['worst_step_s'])} | {r['steps']} | "
                f"{r['converged']}/{r['long_steps']} | {_fmt(r['rms_mm'])} | "
                f"{_fmt(r['max_mm'])} | {_fmt(r['curl_deg'])} | {r['residual_n']:.1e} | "
                f"{r['penetrations_end']} | {r['crossings_max']} | {r['inverted_max']} |")
        lines.append('')
    if flower:
        lines.append(flower_ensembles.markdown(flower, meta['quick']))
    lines += ['## Cost per scene', '',
              'One long step (the first, 0 to 0.5 h) with the defaults. A garden is N '
              'flowers, each its own `Simulation` sharing the one bloom; no contact is '
              'tested between flowers whose bounding spheres are apart.', '',
              '| scene | nodes | free nodes | wall s | short steps |',
              '|---|---:|---:|---:|---:|']
    for c in costs:
        lines.append(f"| {c['scene']} | {c['nodes']} | {c['free_nodes']} | "
                     f"{_fmt(c['wall_s'])} | {c['short_steps']} |")
    lines.append('')
    return '\n'.join(lines)


README_BEGIN = '<!-- tradeoff: generated by bench/tradeoff.py; do not edit -->'
README_END = '<!-- /tradeoff -->'


def write_readme(flower, quick, meta, path):
    """Replace the README's block between README_BEGIN and README_END with the flower's
    compact table (nothing if the file or its markers are missing)."""
    try:
        with open(path, encoding='utf-8') as f:
            text = f.read()
    except OSError:
        return False
    a, b = text.find(README_BEGIN), text.find(README_END)
    if a < 0 or b < a:
        return False
    body = [README_BEGIN, '', f"The whole flower's 5 h fade (gamma_i 0.7) over seeds of its "
            f"natural variation, each setting against the reference ensemble (every long "
            f"step at rest to 1e-9 N): the Wasserstein-1 distance of what a user sees, the "
            f"first row the noise floor (a second reference ensemble). {meta['cpu']}, "
            'each fade on one core of 2 shared ones whose load changed over the sweep: '
            'compare costs by iterations.', '']
    body += flower_ensembles.readme_table(flower, quick)
    text = text[:a] + '\n'.join(body) + '\n\n' + text[b:]
    with open(path, 'w', encoding='utf-8') as f:
        f.write(text)
    return True


def plot(results, flower, quick, path):
    """Wall time against error: the pillar node by node, the flower as distributions."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    panels = [s for s in ('pillar',) if any(r['scene'] == s for r in results)]
    count = len(panels) + (1 if flower else 0)
    fig, axes = plt.subplots(1, count, figsize=(6.5 * count, 5.5), squeeze=False)
    for ax, scene in zip(axes[0], panels):
        for r in (r for r in results if r['scene'] == scene):
            marker = '^' if r['solver'] == 'newton' else 'o'
            color = 'tab:red' if r['preset'] else (
                'tab:purple' if r['solver'] == 'newton' else 'tab:blue')
            ax.scatter(max(r['wall_s'], 1e-3), max(r['rms_mm'], 1e-4), marker=marker,
                       color=color, zorder=3)
            ax.annotate(r['label'], (max(r['wall_s'], 1e-3), max(r['rms_mm'], 1e-4)),
                        fontsize=7, xytext=(4, 3), textcoords='offset points')
        ax.set_xscale('log')
        ax.set_yscale('log')
        ax.set_xlabel('wall time of the fade [s]')
        ax.set_ylabel('worst RMS node distance to the reference [mm]')
        ax.set_title(f'{scene}: triangles newton (rest state), circles dynamics', fontsize=9)
        ax.grid(True, which='both', alpha=0.3)
    if flower:
        flower_ensembles.plot_panel(axes[0][-1], flower, quick)
    fig.tight_layout()
    os.makedirs(os.path.dirname(path), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='a subset in under a minute')
    parser.add_argument('--repeats', type=int, default=3)
    parser.add_argument('--json', action='store_true')
    _common.add_output_arguments(parser, 'msg_docs/tradeoff.md and msg_docs/img/tradeoff.png')
    parser.add_argument('--scenes', default='pillar,flower',
                        help='comma-separated subset of pillar,flower')
    parser.add_argument('--flower-hours', type=float, default=None,
                        help='plant time of the flower fades [h] (default 5, --quick 0.5)')
    sweep.add_arguments(parser)
    args = parser.parse_args(argv)
    start = time.perf_counter()
    load = _common.machine_load()
    scenes = tuple(s for s in args.scenes.split(',') if s)
    end = {'pillar': 1.5 if args.quick else None, 'flower': 0.5 if args.quick else None}
    if args.flower_hours is not None:
        end['flower'] = args.flower_hours
    options = sweep.options(args)
    options['progress'] = options['progress'] and not args.json
    rows = [s for s in settings(args.quick) if s.scene in scenes]
    flower_rows = flower_ensembles.settings(args.quick, preset_setting) \
        if 'flower' in scenes else []
    with sweep.executor_from(args) as executor:
        ref_options = dict(options)
        ref_options.pop('cache_dir')    # references live in bench/.cache
        node_scenes = [s for s in scenes if s != 'flower']
        ref_list = reference.load_or_compute_many(
            [base_config(s) for s in node_scenes], end_h=[end[s] for s in node_scenes],
            executor=executor, **ref_options) if node_scenes else []
        # A preset equal to a row of the sweep is that row: one task, measured once.
        fades, stats = sweep.run([setting_task(r, end[r.scene], args.repeats) for r in rows],
                                 executor=executor, prefix='tradeoff', **options)
        ensembles, ens_stats = flower_ensembles.run(flower_rows, args.quick, executor,
                                                    options) if flower_rows else ({}, None)
    where = f'{stats.where}, {stats.workers} worker' + ('s' if stats.workers > 1 else '')
    cached = stats.cached + (ens_stats.cached if ens_stats else 0)
    total = stats.tasks + (ens_stats.tasks if ens_stats else 0)
    if cached:
        where += f'; {cached} of {total} fades timed by an earlier run (cache)'
    refs, meta_ref = {}, {}
    for scene, ref in zip(node_scenes, ref_list):
        refs[scene] = (Simulation(base_config(scene)), ref)
        meta_ref[scene] = {'short_steps': int(np.sum(ref['short_steps'])),
                           'residual_n': [float(r) for r in ref['residual_n']]}
    results = []
    for setting, fade in zip(rows, fades):
        r = measure(setting, fade, refs)
        results.append(r)
        if not args.json:
            print(f"{r['scene']:6s} {r['label']:28s} {r['wall_s']:8.3f} s  RMS "
                  f"{r['rms_mm']:7.3f} mm  max {r['max_mm']:7.3f} mm  curl "
                  f"{r['curl_deg']:6.2f} deg  residual {r['residual_n']:.1e} N  "
                  f"rest {r['converged']}/{r['long_steps']}  pen {r['penetrations_end']}  "
                  f"crossings {r['crossings_max']}  inv {r['inverted_max']}",
                  flush=True)
    flower = flower_ensembles.analyse(flower_rows, ensembles, args.quick) if flower_rows else []
    if not args.json:
        for r in flower:
            print(f"flower {r['label']:36s} {r['seeds']:3d} seeds  {r['wall_s']:8.3f} s  "
                  f"min q {r['min_q']:.2g}  crossings {r['crossings_max']}  "
                  f"inv {r['inverted_max']}  {flower_ensembles.verdict(r)}", flush=True)
    if 'flower' in scenes:
        warm_up()
        costs = scene_costs(args.quick)
    else:
        costs = []
    meta = {'quick': args.quick, 'date': time.strftime('%Y-%m-%d'), 'repeats': args.repeats,
            'cpu': _common.cpu_name(), 'reference': meta_ref, 'where': where,
            'load_1min': load['load_1min'],
            'end_h': ' and '.join(f"{end[s] or 5.0:g} h ({s})" for s in scenes),
            'total_s': time.perf_counter() - start}
    if not args.no_write:
        table = _common.output_path(TABLE_NAME, quick=args.quick, write=args.write)
        os.makedirs(os.path.dirname(table), exist_ok=True)
        with open(table, 'w', encoding='utf-8') as f:
            f.write(markdown(results, costs, meta, flower))
        plot(results, flower, args.quick,
             _common.output_path(PLOT_NAME, quick=args.quick, write=args.write))
        meta['written'] = [os.path.relpath(table, REPO)]
        readme = os.path.join(os.path.dirname(_common.MSG_DOCS), 'README.md')
        if flower and (args.write or not args.quick) and \
                write_readme(flower, args.quick, meta, readme):
            meta['written'].append(os.path.relpath(readme, REPO))
        if not args.json:
            print(f'wrote {os.path.relpath(table, REPO)} and its plot', file=sys.stderr)
    if args.json:
        for r in results:
            r.pop('per_step')
        print(json.dumps({'results': results, 'flower': flower, 'scene_costs': costs,
                          'meta': meta}, indent=1, default=float))
    else:
        for c in costs:
            print(f"{c['scene']:14s} {c['nodes']:5d} nodes  {c['wall_s']:7.3f} s")
        print(f"total {meta['total_s']:.0f} s")


if __name__ == '__main__':
    main()
