"""msg_docs/performance.md: today's figures, from the benches, in one run.

    make performance                      # python bench/performance.py
    python bench/performance.py --quick   # a minute or two: build/bench-quick/performance.md
    python bench/performance.py --render-only [--quick]   # the page again from the saved JSON

What it measures (each part the bench's own measurement, side by side in this run):

* a fade per preset of ``params/`` (every ``/**`` file: ``flower.yaml``, ``accurate.yaml``,
  ``day.yaml``, ``paper.yaml``, ``fast.yaml``, ``live.yaml``, ``pillar.yaml``), from its start
  to the end of its fade, in this process, the presets interleaved round by round
  (``--repeats``): the solver's seconds (the sum of the long steps' ``wall_s``), Newton
  iterations or short steps, exact crossings and inverted cells at the end, and each preset's
  time over the default flower's *of the same round* (the median of those ratios);
* the first start after set-up (``bench/startup.py --json``: the node's first Marker after
  the set-up's warm-up, beside a cold and a warm start);
* one short step of the paper's dynamics and its parts (``bench/step_cost.py --json``);
* steering latency while the flower steps (``bench/steering.py --json``);
* a Marker to the wire (``bench/marker_wire.py --json``).

``params/garden.yaml`` (several nodes) is not faded: each flower of a garden steps alone,
so it costs its flowers' sum. Speed against accuracy is ``make tradeoff``
(msg_docs/tradeoff.md); the history of these figures is msg_docs/journal.md.

Every bench's JSON is kept in ``build/performance/`` (``build/bench-quick/performance/``
with ``--quick``), and ``--render-only`` writes the page again from it (``--resume`` measures only what an
interrupted run left out). ``--quick`` fades
only the cheap presets (pillar, fast, live), shortens the step, steering and Marker
rounds and skips the start-up bench (its cold start compiles every kernel: minutes); it
writes into ``build/bench-quick/`` unless ``--write`` (``bench/_common.py``). The page
names the CPU and the load and states medians and ratios: the machine may be shared, so a
single wall time says little. No dates or commit ids: the page is regenerated, not edited.
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import time

import _common

BENCH = _common.BENCH
FULL_PRESETS = ('flower', 'accurate', 'day', 'paper', 'fast', 'live', 'pillar')
QUICK_PRESETS = ('pillar', 'fast', 'live')
REFERENCE = {'full': 'flower', 'quick': 'pillar'}   # the ratios' denominator
# The paper's delta_x rule never rests on a varied flower from 2.5 h on (its long steps run
# to the 200,000-step cap, minutes each): capped as the trade table caps it.
CAPS = {'paper': 20_000}
SUBPROCESS_TIMEOUT_S = 3600.0


def raw_dir(quick):
    """Where the benches' JSON of this run is kept."""
    root = _common.SCRATCH if quick else os.path.join(_common.REPO, 'build')
    return os.path.join(root, 'performance')


# ----- the fades ------------------------------------------------------------------------------
def fade_once(name):
    """Fade ``params/<name>.yaml`` from its start to the end of its fade; a dict of the
    solver's seconds and work and the audit at the end."""
    from asagao_ros.core import Simulation
    cfg = _config(name)
    sim = Simulation(cfg)
    solver_s, work, settled, capped = 0.0, 0, True, 0
    begin = time.perf_counter()
    while sim.plant_time_h < cfg.fade_duration_h - 1e-9:
        report = sim.long_step()
        solver_s += report.wall_s
        work += report.short_steps
        settled = settled and report.settled
        capped += bool(report.hit_cap)
    wall_s = time.perf_counter() - begin
    return {'solver_s': solver_s, 'wall_s': wall_s, 'work': work, 'settled': settled,
            'capped_long_steps': capped,
            'crossings': int(sim.self_intersections()),
            'inverted_cells': int(sim.inverted_cells())}


def _config(name):
    """``params/<name>.yaml``'s SimConfig, with its cap of :data:`CAPS` if any."""
    cfg = _common.scene_config(params_file=_common.params_path(name))
    return cfg.replace(max_short_steps=CAPS[name]) if name in CAPS else cfg


def describe_preset(name):
    """The preset's solver, scene and span, as the page names them."""
    cfg = _config(name)
    start_h = -float(cfg.bloom_duration_h) if getattr(cfg, 'start', 'bloom') == 'bud' else 0.0
    return {'scene': cfg.scene, 'solver': cfg.solver, 'start_h': start_h,
            'end_h': float(cfg.fade_duration_h), 'cap': CAPS.get(name),
            'tolerance': (f'{_sci(cfg.residual_tolerance_n)} N' if cfg.solver == 'newton'
                          else f'delta_x {_sci(cfg.delta_x_m)} m')}


def _sci(value):
    """A tolerance in short scientific form: 1e-07 and 0.0001 as 1e-7 and 1e-4."""
    mantissa, _, exponent = f'{value:.6e}'.partition('e')
    mantissa = mantissa.rstrip('0').rstrip('.')
    return mantissa if int(exponent) == 0 else f'{mantissa}e{int(exponent)}'


def fades(presets, repeats, log):
    """Every preset faded ``repeats`` times, interleaved; {name: {...}}."""
    from asagao_ros.core import Simulation
    # Unmeasured: compile or load every kernel a preset calls (the cheap presets' whole
    # fades reach the contact kernels, the others' first long step their own).
    for name in presets:
        if name in QUICK_PRESETS:
            fade_once(name)
        else:
            Simulation(_config(name)).long_step()
    runs = {name: [] for name in presets}
    for r in range(repeats):
        for name in presets:
            runs[name].append(fade_once(name))
            log(f'fades round {r + 1}/{repeats}: {name} {runs[name][-1]["solver_s"]:.2f} s')
    return {name: {**describe_preset(name), 'runs': done} for name, done in runs.items()}


# ----- the other benches, as subprocesses -----------------------------------------------------
def _bench(script, args, log):
    """Run ``bench/<script>`` with ``args`` (niced like its caller); its stdout."""
    cmd = [sys.executable, os.path.join(BENCH, script), *args]
    log('running ' + ' '.join([os.path.join('bench', script), *args]))
    result = subprocess.run(cmd, cwd=_common.REPO, env=_common.child_env(),
                            capture_output=True, text=True, timeout=SUBPROCESS_TIMEOUT_S)
    if result.returncode != 0:
        raise RuntimeError(f'{script} failed ({result.returncode}): {result.stderr[-2000:]}')
    return result.stdout


def _last_json(text):
    """The JSON document a bench printed last (some print a summary before it)."""
    start = text.rfind('\n{') + 1 if not text.startswith('{') else 0
    return json.loads(text[start:])


def step_cost(quick, log):
    args = ['--repeats', '3', '--steps', '50'] if quick else ['--repeats', '15']
    return _last_json(_bench('step_cost.py', [*args, '--json'], log))


def marker_wire(quick, log):
    args = ['--repeats', '5'] if quick else ['--repeats', '31']
    return _last_json(_bench('marker_wire.py', [*args, '--json'], log))


def steering(quick, log):
    args = ['--sets', '6'] if quick else ['--sets', '90']
    return _last_json(_bench('steering.py', [*args, '--json'], log))


def startup(repeats, log, folder):
    """bench/startup.py's JSON, or ``{'error': ...}`` when it failed (the page says so;
    ``--resume`` tries it again)."""
    path = os.path.join(folder, 'startup.json')
    try:
        _bench('startup.py', ['--repeats', str(repeats), '--json', path], log)
    except (RuntimeError, subprocess.TimeoutExpired) as error:
        return {'error': str(error).strip().splitlines()[-1][:300]}
    with open(path, encoding='utf-8') as f:
        return json.load(f)


# ----- the page -------------------------------------------------------------------------------
def _median(values):
    return statistics.median(values) if values else float('nan')


def _fmt_s(seconds):
    return f'{seconds:.3f}' if seconds < 1 else f'{seconds:.2f}' if seconds < 10 else \
        f'{seconds:.1f}'


def _span(values):
    """'31' or '25-28': the smallest and largest of ``values``."""
    low, high = min(values), max(values)
    return f'{low}' if low == high else f'{low}-{high}'


def _fmt_ratio(ratio):
    return f'{ratio:.0f}x' if ratio >= 10 else f'{ratio:.2f}x' if ratio >= 0.1 else \
        f'{ratio:.2g}x'


def fade_rows(result):
    """The fade table's rows: the preset, what it solves, medians and ratios."""
    done = result['fades']
    ref = result['reference']
    ref_runs = done[ref]['runs']
    rows = []
    for name, entry in done.items():
        runs = entry['runs']
        ratios = [run['solver_s'] / ref_run['solver_s']
                  for run, ref_run in zip(runs, ref_runs) if ref_run['solver_s'] > 0]
        times = [run['solver_s'] for run in runs]
        work = sorted({run['work'] for run in runs})
        unit = 'iterations' if entry['solver'] == 'newton' else 'short steps'
        span = f"{entry['start_h']:g} to {entry['end_h']:g} h"
        capped = max(run.get('capped_long_steps', 0) for run in runs)
        tolerance = entry['tolerance'] + (
            f", capped at {entry['cap']:,} ({capped} long steps at the cap)"
            if entry.get('cap') else '')
        cells = [f"`{name}.yaml`", entry['scene'], f"{entry['solver']}, {tolerance}",
                 _fmt_s(_median(times)), f'{_fmt_s(min(times))} - {_fmt_s(max(times))}',
                 _fmt_ratio(_median(ratios)), ' / '.join(f'{w:,}' for w in work) + f' {unit}',
                 span, f"{max(run['crossings'] for run in runs):,} / "
                       f"{max(run['inverted_cells'] for run in runs):,}"]
        rows.append('| ' + ' | '.join(str(c) for c in cells) + ' |')
    return rows


def render(result):
    """The page's Markdown text."""
    quick = result['quick']
    lines = [
        '# Performance',
        '',
        'Today\'s figures of [asagao_ros](../README.md), written by `make performance`',
        '(`python bench/performance.py`, about {:.0f} min here): regenerate the page rather than'.format(
            result['total_s'] / 60.0),
        'edit it. Speed against accuracy, knob by knob: [tradeoff.md](tradeoff.md); what is',
        'not reached: [limits.md](limits.md); how the figures came to be: [journal.md](journal.md).',
        '',
        f"Measured on {result['cpu']} ({result['cores']} cores), load average "
        f"{result['load_start']:.2f} at the start and {result['load_end']:.2f} at the end. The",
        'cores may be shared with other work, so read the medians and the ratios (each taken',
        'side by side in this run), not a single wall time.',
    ]
    if quick:
        lines += ['', '**A `--quick` run** (cheap presets, short rounds, no start-up bench): a '
                  'smoke test of the generator, not the figures.']
    fades_ = result['fades']
    ref = result['reference']
    repeats = len(fades_[ref]['runs'])
    lines += [
        '',
        '## A fade per preset',
        '',
        f'Each preset of `params/` from its start to the end of its fade, {repeats} rounds, the',
        'presets interleaved in each round; seconds are the solver\'s (the long steps\' sum),',
        f'"x `{ref}.yaml`" is the median over rounds of the preset\'s time over the `{ref}.yaml`',
        'fade of the same round. Crossings / inverted: exact edge-triangle crossings and',
        'inverted cells at the end (the worst round).' + ''.join(
            f' `{name}.yaml` is capped at {cap:,} short steps a long step, as the trade table'
            ' caps it: its delta_x rule never rests on a varied flower from 2.5 h on'
            ' ([limits.md](limits.md)).' for name, cap in CAPS.items() if name in fades_),
        '',
        f'| preset | scene | solver | median s | range s | x `{ref}.yaml` | work | span | '
        'crossings / inverted |',
        '|---|---|---|---:|---:|---:|---|---|---:|',
        *fade_rows(result),
    ]
    if 'day' in fades_ and 'flower' in fades_:
        ratios = [d['solver_s'] / f['solver_s']
                  for d, f in zip(fades_['day']['runs'], fades_['flower']['runs'])]
        lines += ['', f'The day (`day.yaml`, bud to 5 h) takes {_median(ratios):.2f}x the fade '
                  'alone (target: under 2x).']
    lines += ['', '`garden.yaml` is not faded: each flower of a garden steps alone, so a '
              'garden costs its flowers\' sum.']
    s = result.get('startup')
    lines += ['', '## Start-up', '']
    if s and 'error' in s:
        lines += [f"`bench/startup.py` failed in this run: `{s['error']}`."]
    elif s:
        lines += [
            f"`bench/startup.py`: process start to the first `~/flower` Marker of `asagao_sim` "
            f"({s['scene']}), median of {s['repeats']} rounds of three starts side by side:",
            '',
            '| start | median s | kernels compiled |',
            '|---|---:|---:|',
            f"| **first start after set-up** (`make venv`'s warm-up done) | "
            f"**{s['after_setup_start_s']['median']:.2f}** | "
            f"{max(s['kernels_compiled']['after_setup'])} |",
            f"| second start (warm caches) | {s['second_start_s']['median']:.2f} | "
            f"{max(s['kernels_compiled']['second'])} |",
            f"| first start, empty caches (no set-up) | {s['first_start_s']['median']:.1f} | "
            f"{_span(s['kernels_compiled']['first'])} |",
            '',
            f"After set-up the first start is {s['ratio_first_to_after_setup']:.0f}x faster than "
            f"the cold one and {s['ratio_after_setup_to_second']:.2f}x the warm one; the warm-up "
            f"itself (`python -m asagao_ros.core.warmup --params-file params/flower.yaml`) takes "
            f"{s['warm_up_s']['median']:.0f} s (median).",
        ]
    else:
        lines += ['Not measured in a `--quick` run (`python bench/startup.py`).']
    c = result['step_cost']
    m = c['median_us']
    lines += [
        '', '## One short step of the paper\'s dynamics', '',
        f"`bench/step_cost.py`: the flower 1 h into the paper's dynamics ({c['pairs']:,} "
        f"candidate pairs, {c['near_pairs']:,} near ones), medians of {c['repeats']} interleaved "
        f"rounds of {c['steps']} steps:",
        '',
        '| part | median us |',
        '|---|---:|',
        f"| forces (springs, gravity) | {m['forces']:.1f} |",
        f"| integration | {m['integration']:.1f} |",
        f"| collision (near pairs' forces and crossing test) | {m['collision_per_step']:.1f} |",
        f"| candidate list rebuild with distance bounds | {m['candidate_build']:,.0f} |",
        f"| plain NumPy forces + integration | {m['numpy_forces_and_integration']:,.0f} |",
        '',
        f"Plain NumPy takes {c['numpy_over_numba_forces_and_integration']:.0f}x the Numba "
        'kernels for forces and integration. The default solver (`newton`) takes no short '
        'steps: its cost is the fade table\'s iterations.',
    ]
    st = result['steering']
    lat = st['latency']

    def lrow(kind, label):
        v = lat.get(kind, {})
        if not v.get('n'):
            return f'| {label} | 0 | | | |'
        return (f"| {label} | {v['n']} | {v['p50_ms']:.1f} | {v['p95_ms']:.1f} | "
                f"{v['max_ms']:.1f} |")
    lines += [
        '', '## Steering', '',
        '`bench/steering.py`: requests to `asagao_sim` while the default flower steps (the node '
        'and this process on the same cores), timed from request to answer:',
        '',
        '| request | n | p50 ms | p95 ms | max ms |',
        '|---|---:|---:|---:|---:|',
        lrow('set', '`SetParameters` (`gamma_inner`; a set from Foxglove is one of these)'),
    ]
    # The default flower relaxes almost all the time: when every set came during a long
    # step, the row of those would repeat the one above, so a sentence says it instead.
    every_set_relaxing = \
        lat.get('set while relaxing', {}).get('n') == lat.get('set', {}).get('n')
    if not every_set_relaxing:
        lines.append(lrow('set while relaxing', '... while a long step relaxes'))
    lines += [lrow('service', '`~/step`, `~/pause`'), '']
    if every_set_relaxing:
        lines += ['Every set came while a long step relaxed.', '']
    lines += [
        f"Target: p95 at most 100 ms. The last set took effect: "
        f"{'yes' if st['last_set_took_effect'] else 'no'}; the node's frames "
        f"{st['frame_wall_p50_ms']:.0f} ms median, {st['frame_wall_max_ms']:.0f} ms at most "
        f"(load {st['load_1min']:.1f} during the run).",
    ]
    w = result['marker_wire']
    lines += [
        '', '## A Marker to the wire', '',
        '`bench/marker_wire.py`: a flower-sized `TRIANGLE_LIST` (7,500 points and colours) to '
        f"the bytes a publisher sends, median of {w['repeats']} interleaved rounds: "
        f"`encode_marker` {w['fast_ms_median']:.2f} ms against message objects and "
        f"`serialize_message` {w['slow_ms_median']:.1f} ms, **{w['speedup']:.0f}x**.",
        '',
    ]
    return '\n'.join(lines)


def measure(args, saved, log):
    """Every part measured (or, with ``--resume``, only those the saved run lacks), the
    JSON saved after each part; the result."""
    mode = 'quick' if args.quick else 'full'
    repeats = args.repeats or (2 if args.quick else 3)
    result = {}
    if args.resume and os.path.exists(saved):
        with open(saved, encoding='utf-8') as f:
            result = json.load(f)
    if result.get('quick') != args.quick:
        result = {}
    result.setdefault('quick', args.quick)
    result.setdefault('cpu', _common.cpu_name())
    result.setdefault('cores', os.cpu_count())
    result.setdefault('load_start', os.getloadavg()[0])
    result.setdefault('reference', REFERENCE[mode])
    result.setdefault('measured_s', 0.0)
    parts = [('fades', lambda: fades(QUICK_PRESETS if args.quick else FULL_PRESETS, repeats,
                                     log)),
             ('step_cost', lambda: step_cost(args.quick, log)),
             ('marker_wire', lambda: marker_wire(args.quick, log)),
             ('steering', lambda: steering(args.quick, log)),
             ('startup', lambda: None if args.quick else startup(args.startup_repeats, log,
                                                                  os.path.dirname(saved)))]
    for name, run in parts:
        if name in result and not (isinstance(result[name], dict) and 'error' in result[name]):
            continue
        begin = time.perf_counter()
        result[name] = run()
        result['measured_s'] += time.perf_counter() - begin
        result['load_end'] = os.getloadavg()[0]
        result['total_s'] = result['measured_s']
        with open(saved, 'w', encoding='utf-8') as f:
            json.dump(result, f, indent=1)
    return result


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true',
                        help='cheap presets, short rounds, no start-up bench (a minute or two)')
    parser.add_argument('--repeats', type=int, help='rounds of the fades (default 3, quick 2)')
    parser.add_argument('--startup-repeats', type=int, default=3,
                        help='rounds of bench/startup.py (default 3; each compiles every '
                             'kernel twice: minutes)')
    parser.add_argument('--resume', action='store_true',
                        help="keep the parts the last (interrupted) run saved, measure the rest")
    parser.add_argument('--render-only', action='store_true',
                        help="write the page from the last run's JSON, measuring nothing")
    _common.add_output_arguments(parser, 'msg_docs/performance.md')
    args = parser.parse_args(argv)
    folder = raw_dir(args.quick)
    os.makedirs(folder, exist_ok=True)
    saved = os.path.join(folder, 'performance.json')

    def log(text):
        print(text, file=sys.stderr, flush=True)

    if args.render_only:
        with open(saved, encoding='utf-8') as f:
            result = json.load(f)
    else:
        result = measure(args, saved, log)
    text = render(result)
    if not args.no_write:
        path = _common.output_path('performance.md', quick=args.quick, write=args.write)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with open(path, 'w', encoding='utf-8') as f:
            f.write(text)
        log(f'wrote {os.path.relpath(path, _common.REPO)}')
    else:
        print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
