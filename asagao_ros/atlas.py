"""The fading atlas: every (gamma_i, gamma_o) of a grid faded, as a table and a picture.

    python -m asagao_ros.atlas [--scene pillar|flower|both] [--grid 6x4] [--flower-grid 3x2]
                               [--seeds 8] [--params-file FILE] [--end-hours H]
                               [--workers N | --scheduler tcp://HOST:PORT] [--output-dir DIR]

For each scene, a grid of gamma_i x gamma_o (default 6 x 4 over gamma_i 0.1-0.95 and
gamma_o 0-0.3) fades from the bloom to the end of the fade with the scene's rest-state
solver (``params/<scene>_rest.yaml`` where there is one, else ``params/<scene>.yaml``:
Newton, contact-safe) or the configuration of ``--params-file``, each cell over
``--seeds`` seeds of the natural variation (one where the scene has none: the pillar). Slow for the flower: a
Newton flower fade takes one to tens of CPU minutes depending on gamma_i (``msg_docs/
atlas.md`` has the measured times), so ``--flower-grid 3x2`` is the quick look. The fades run through :mod:`asagao_ros.sweep` (a
LocalCluster with one worker per core, an existing cluster, or serially; results cached by
content, so a rerun only computes what changed and an interrupted atlas resumes).

Writes ``DIR/atlas.md`` (default ``msg_docs/``): per scene a table of the final tip curl
[deg], tip height [mm], flower radius [mm] and its shrink ratio against the bloom, the
plant time of the first contact [h], the wall time of the fade [s] and the largest exact
self-intersection and inverted-cell counts over its long steps
(:mod:`asagao_ros.core.audit`); and ``DIR/img/atlas-<scene>.png``, the final shapes in
side view (the paper's Fig. 9 over the whole plane; :func:`draw_side_view`, shared with
``bench/fig9.py``). No ROS involved.
"""
import argparse
import os
import sys
import time

import numpy as np

from asagao_ros import sweep

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENES = ('pillar', 'flower')
DEFAULT_GRID = (6, 4)
GAMMA_INNER_RANGE = (0.1, 0.95)
GAMMA_OUTER_RANGE = (0.0, 0.3)


# ----------------------------------------------------------------------------------------
# Configurations
# ----------------------------------------------------------------------------------------

def default_params_file(scene):
    """The scene's rest-state preset in this checkout (``params/<scene>_rest.yaml``, or
    ``params/<scene>.yaml`` once that is the rest state), or None."""
    for name in (f'{scene}_rest.yaml', f'{scene}.yaml'):
        path = os.path.join(REPO, 'params', name)
        if os.path.isfile(path):
            return path
    return None


def scene_config(scene, params_file=None):
    """The SimConfig of ``scene`` from a ROS 2 params file (default
    :func:`default_params_file`; without one, the defaults with ``solver='newton'``)."""
    from asagao_ros.core import parameters
    from asagao_ros.core.simulation import SimConfig
    from asagao_ros.render import load_params
    path = params_file or default_params_file(scene)
    if path is None:
        return SimConfig(scene=scene, solver='newton')
    return parameters.config_from_values(load_params(path)).replace(scene=scene)


def parse_grid(text):
    """'6x4' -> (6, 4): gamma_i values by gamma_o values."""
    try:
        inner, outer = (int(v) for v in text.lower().split('x'))
    except ValueError:
        raise argparse.ArgumentTypeError(f'a grid is IxO, e.g. 6x4, got {text!r}') from None
    if inner < 1 or outer < 1:
        raise argparse.ArgumentTypeError(f'a grid needs at least 1x1, got {text!r}')
    return inner, outer


def grid_values(count, low, high):
    """``count`` evenly spaced values from low to high (rounded to 1e-9, so 0.44 is 0.44)."""
    if count == 1:
        return [round(float(low), 9)]
    return [round(float(v), 9) for v in np.linspace(low, high, count)]


def seed_count(config, seeds):
    """Seeds per cell: ``seeds`` where the scene has a natural variation to sample, 1
    where it has none (``variation`` 0: every seed is the same flower)."""
    return max(1, int(seeds)) if config.variation > 0 else 1


def atlas_tasks(config, gammas_inner, gammas_outer, end_h=None, seeds=1):
    """``seeds`` :class:`sweep.FadeTask` per (gamma_o, gamma_i), gamma_o major, seed minor
    (seeds 0 .. seeds-1 of the natural variation)."""
    hours = sweep.plant_hours(config, end_h)
    return [sweep.FadeTask(config.replace(gamma_inner=gi, gamma_outer=go, seed=k), hours,
                           label=f'{config.scene} gamma_i {gi:g} gamma_o {go:g} seed {k}')
            for go in gammas_outer for gi in gammas_inner for k in range(seeds)]


# ----------------------------------------------------------------------------------------
# Measures of one result
# ----------------------------------------------------------------------------------------

def summary(result):
    """The table row of one fade result (:func:`sweep.run_task`, with ``descriptors`` per
    long step from :func:`asagao_ros.ensemble.describe_results`) as a dict; ``error`` set
    if the core refused or lost the configuration."""
    if 'error' in result:
        return {'error': str(result['error'])}
    final = result['descriptors'][-1] if 'descriptors' in result else {}
    contacts = np.flatnonzero(result['contacts'] > 0)
    bloom_radius = float(result['bloom_flower_radius_m'])
    radius = float(result['flower_radius_m'][-1])
    return {
        'tip_curl_deg': float(result['tip_curl_deg'][-1]),
        'tip_height_m': float(result['tip_height_m'][-1]),
        'flower_radius_m': radius,
        'shrink_ratio': radius / bloom_radius,
        'first_contact_h': float(result['hours'][contacts[0]]) if contacts.size else None,
        'wall_s': float(np.sum(result['wall_s'])),
        'cpu_s': float(np.sum(result['cpu_s'])),
        'self_intersections': int(np.max(result['self_intersections'])),
        'inverted_cells': int(np.max(result['inverted_cells'])),
        'settled': int(np.sum(result['settled'])), 'long_steps': int(result['hours'].size),
        'iterations': int(np.sum(result['short_steps'])),
        'aperture': np.nan if final.get('aperture') is None else float(final['aperture']),
    }


def cell_summary(members):
    """One cell over its seeds: the mean and standard deviation of the final tip curl
    and mouth aperture, the worst audit counts, the median wall time, and ``median``:
    the index of the member whose tip curl is the median one (the picture's)."""
    rows = [summary(r) for r in members]
    good = [(k, r) for k, r in enumerate(rows) if 'error' not in r]
    if not good:
        return {'error': rows[0]['error'], 'seeds': len(rows)}
    curl = np.array([r['tip_curl_deg'] for _, r in good])
    aperture = np.array([r['aperture'] for _, r in good])
    order = np.argsort(curl, kind='stable')
    median = good[int(order[(len(order) - 1) // 2])][0]
    mean = {name: float(np.mean([r[name] for _, r in good]))
            for name in ('tip_height_m', 'flower_radius_m', 'shrink_ratio')}
    return {
        'seeds': len(rows), 'failed': len(rows) - len(good), 'median': median,
        'curl_mean_deg': float(curl.mean()), 'curl_sd_deg': float(curl.std(ddof=1)) if curl.size > 1 else 0.0,
        'aperture_mean': float(aperture.mean()),
        'aperture_sd': float(aperture.std(ddof=1)) if aperture.size > 1 else 0.0,
        **mean,
        'wall_s': float(np.median([r['wall_s'] for _, r in good])),
        'cpu_s': float(np.median([r['cpu_s'] for _, r in good])),
        'self_intersections': max(r['self_intersections'] for _, r in good),
        'inverted_cells': max(r['inverted_cells'] for _, r in good),
        'settled': sum(r['settled'] for _, r in good),
        'long_steps': sum(r['long_steps'] for _, r in good),
        'first_contact_h': rows[median]['first_contact_h'],
    }


# ----------------------------------------------------------------------------------------
# Drawing (shared with bench/fig9.py)
# ----------------------------------------------------------------------------------------

def side_view(x, base_nodes):
    """Positions [n, 3] m -> (radius outward along the base direction of ``base_nodes``,
    height) [mm]: the vertical plane through the axis and that pillar's base."""
    outward = x[base_nodes, :2].mean(axis=0)
    outward /= np.linalg.norm(outward)
    return np.c_[x[:, :2] @ outward, x[:, 2]] * 1e3


def draw_side_view(ax, triangles, base_nodes, bloom, positions):
    """Draw the bloom (grey, behind) and ``positions`` (petal colours) of a mesh in side
    view on the matplotlib axes ``ax``, projected on the plane of :func:`side_view`."""
    from matplotlib.collections import PolyCollection
    for x, face, edge in ((bloom, '#dddddd', '#bbbbbb'), (positions, '#f2a7c8', '#7a2d55')):
        view = side_view(x, base_nodes)
        ax.add_collection(PolyCollection(view[triangles], facecolor=face, edgecolor=edge,
                                         linewidth=0.2))
    ax.set_aspect('equal')
    ax.autoscale_view()


def scene_topology(config):
    """The topology of ``config``'s scene (cheap: no Simulation is built)."""
    from asagao_ros.core.scene import topology as topo
    if config.scene == 'pillar':
        return topo.pillar_topology(config.sections)
    return topo.flower_topology(config.sections, config.membrane_columns, config.pillar_count)


def base_nodes_of_first_pillar(topology):
    """The base cross-section of pillar 0 (its nodes come first in every scene)."""
    base = np.flatnonzero(topology.node_section == 0)
    return base[:4]


def picture(config, gammas_inner, gammas_outer, cells, path, end_h):
    """The grid of final shapes (rows gamma_o, columns gamma_i) after ``end_h`` [h],
    each cell's median member over its seeds (``cells``: per cell its list of results),
    written to ``path``."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    t = scene_topology(config)
    base = base_nodes_of_first_pillar(t)
    ni, no = len(gammas_inner), len(gammas_outer)
    size = 2.3 if config.scene == 'pillar' else 2.6
    fig, axes = plt.subplots(no, ni, figsize=(size * ni + 0.6, size * no + 0.6),
                             sharex=True, sharey=True, squeeze=False)
    for k, members in enumerate(cells):
        row, col = divmod(k, ni)
        ax = axes[row][col]
        s = cell_summary(members)
        gi, go = gammas_inner[col], gammas_outer[row]
        if 'error' in s:
            ax.text(0.5, 0.5, s['error'][:60], ha='center', va='center', fontsize=5,
                    wrap=True, transform=ax.transAxes)
        else:
            result = members[s['median']]
            draw_side_view(ax, t.triangles, base, result['bloom_positions'],
                           result['positions'][-1])
            spread = f" +- {s['curl_sd_deg']:.0f}" if s['seeds'] > 1 else ''
            ax.set_title(f"curl {s['curl_mean_deg']:.0f}{spread} deg, "
                         f"x {s['self_intersections']}, inv {s['inverted_cells']}",
                         fontsize=6.5)
        if row == no - 1:
            ax.set_xlabel(f'gamma_i {gi:g}\nradius [mm]', fontsize=7)
        if col == 0:
            ax.set_ylabel(f'gamma_o {go:g}\nheight [mm]', fontsize=7)
        ax.tick_params(labelsize=6)
    seeds = len(cells[0]) if cells else 1
    which = f'the median of {seeds} seeds by tip curl, ' if seeds > 1 else ''
    fig.suptitle(f'{config.scene} after {end_h:g} h ({config.solver}), side view of '
                 f'{which}grey: the bloom', fontsize=9)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


# ----------------------------------------------------------------------------------------
# The page
# ----------------------------------------------------------------------------------------

def _fmt_h(value):
    return '-' if value is None else f'{value:g}'


def scene_section(config, gammas_inner, gammas_outer, cells, stats, image_name, end_h):
    """The markdown section of one scene (faded to ``end_h`` [h]): its grid, sweep and
    table, each cell over its seeds (``cells``: per cell its list of results)."""
    rows = [cell_summary(c) for c in cells]
    walls = [r['wall_s'] for c in cells for r in map(summary, c) if 'error' not in r]
    cpus = [r['cpu_s'] for c in cells for r in map(summary, c) if 'error' not in r]
    seeds = len(cells[0]) if cells else 1
    over = (f' Each cell is {seeds} seeds of the natural variation ({config.variation:g}): '
            'mean +- standard deviation over them; the picture shows the seed with the '
            'median tip curl.' if seeds > 1 else ' One fade per cell (no natural variation).')
    lines = [
        f'## {config.scene}', '',
        f'{len(gammas_inner)} x {len(gammas_outer)} grid: gamma_i '
        f"{', '.join(f'{g:g}' for g in gammas_inner)}; gamma_o "
        f"{', '.join(f'{g:g}' for g in gammas_outer)}. Solver `{config.solver}` "
        f'(residual {config.residual_tolerance_n:g} N, at most {config.max_short_steps} '
        f'iterations per long step), D {config.sections}, {config.long_step_h:g} h long '
        f'steps to {end_h:g} h (of a {config.fade_duration_h:g} h fade).{over} Fades: '
        f'{sum(walls):.0f} s of solving in all (largest {max(walls, default=0):.0f} s), '
        f'{sum(cpus):.0f} s of CPU time; this sweep: {stats.computed} computed, '
        f'{stats.cached} from the cache, {stats.wall_s:.0f} s on {stats.where}'
        f"{f' ({stats.workers} workers)' if stats.workers > 1 else ''}.", '',
        f'![{config.scene}: final shapes over the grid](img/{image_name})', '',
        '| gamma_i | gamma_o | tip curl deg | mouth aperture | tip height mm | '
        'flower radius mm | shrink | first contact h | wall s | CPU s | crossings | '
        'inverted | rest |',
        '|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|']
    for k, s in enumerate(rows):
        gi, go = gammas_inner[k % len(gammas_inner)], gammas_outer[k // len(gammas_inner)]
        if 'error' in s:
            lines.append(f"| {gi:g} | {go:g} | {s['error']} |||||||||||")
            continue
        pm = seeds > 1
        curl = f"{s['curl_mean_deg']:.0f}" + (f" +- {s['curl_sd_deg']:.0f}" if pm else '')
        aperture = f"{s['aperture_mean']:.2f}" + (f" +- {s['aperture_sd']:.2f}" if pm else '')
        lines.append(
            f"| {gi:g} | {go:g} | {curl} | {aperture} | {s['tip_height_m'] * 1e3:.1f} | "
            f"{s['flower_radius_m'] * 1e3:.1f} | {s['shrink_ratio']:.3f} | "
            f"{_fmt_h(s['first_contact_h'])} | {s['wall_s']:.2f} | {s['cpu_s']:.2f} | "
            f"{s['self_intersections']} | {s['inverted_cells']} | "
            f"{s['settled']}/{s['long_steps']} |")
    lines.append('')
    return '\n'.join(lines)


def page(sections, meta):
    """The whole msg_docs/atlas.md."""
    head = [
        '# The fading atlas', '',
        '<!-- generated by python -m asagao_ros.atlas; do not edit -->', '',
        f"Generated by `{meta['command']}` ({meta['cpu']}, "
        f"{meta['cores']} cores; load average {meta['load_start']:.2f} at the start and "
        f"{meta['load_end']:.2f} at the end, the cores shared with other work, so wall "
        f"times are upper bounds; {meta['total_s']:.0f} s in all). A cell of the flower "
        'is an ensemble over seeds of its natural variation: one fade is one draw of how '
        'the symmetric bloom buckles (msg_docs/asagao_sim.md).', '',
        'Each cell fades the scene from the bloom with one (gamma_i, gamma_o): the inner '
        'and outer layers contract by those limits (2.4 (2)). Columns: the final tip curl '
        '(the pillars\' cross-section frames rotated from base to tip since the bloom, '
        'positive toward the axis, mean over the pillars), the tip height and the flower '
        'radius (largest distance of a node from the axis) at the end, its ratio to the '
        'bloom\'s radius, the mouth aperture (the open fraction of the tube seen from '
        'above, `core/descriptors.py`), the plant time of the first long step that ends with a contact '
        '(`-`: none), the wall and CPU time of the solving (the CPU time is what the fade '
        'costs on a core of its own), the largest number of exact '
        'edge-triangle self-intersections (`crossings`) and of inverted cells over the long '
        'steps (`core/audit/`; both must be 0), and the long steps that reached the '
        'residual (`rest`). Pictures: side view in the plane of the first pillar, the bloom '
        'in grey behind; rows gamma_o, columns gamma_i.', '']
    return '\n'.join(head + sections)


def main(argv=None):
    parser = argparse.ArgumentParser(prog='python -m asagao_ros.atlas',
                                     description=__doc__.splitlines()[0])
    parser.add_argument('--scene', default='both', choices=SCENES + ('both',))
    parser.add_argument('--params-file', help='ROS 2 params file of the base configuration '
                        '(default params/<scene>_rest.yaml, else params/<scene>.yaml); its '
                        'scene is replaced by --scene')
    parser.add_argument('--grid', type=parse_grid, default=DEFAULT_GRID, metavar='IxO',
                        help='gamma_i values x gamma_o values (default 6x4)')
    for scene in SCENES:
        parser.add_argument(f'--{scene}-grid', type=parse_grid, metavar='IxO',
                            help=f'the grid of the {scene} (default --grid)')
    parser.add_argument('--gamma-inner-range', type=float, nargs=2, metavar=('LO', 'HI'),
                        default=GAMMA_INNER_RANGE)
    parser.add_argument('--gamma-outer-range', type=float, nargs=2, metavar=('LO', 'HI'),
                        default=GAMMA_OUTER_RANGE)
    parser.add_argument('--seeds', type=int, default=8, help='seeds of the natural variation '
                        'per cell (default 8; a scene without variation runs one)')
    parser.add_argument('--end-hours', type=float, help='plant time of the fades [h] '
                        '(default: the whole fade)')
    parser.add_argument('--output-dir', default=os.path.join(REPO, 'msg_docs'),
                        help='where atlas.md and img/atlas-<scene>.png go (default msg_docs)')
    sweep.add_arguments(parser)
    args = parser.parse_args(argv)
    run_options = sweep.options(args)
    start = time.perf_counter()
    load_start = os.getloadavg()[0]
    scenes = SCENES if args.scene == 'both' else (args.scene,)
    sections = []
    with sweep.executor_from(args) as executor:
        for scene in scenes:
            sections.append(_scene(scene, args, executor, run_options))
    command = 'python -m asagao_ros.atlas ' + ' '.join(
        sys.argv[1:] if argv is None else argv)
    meta = {'command': command.strip(), 'cpu': sweep.cpu_name(), 'cores': os.cpu_count(),
            'load_start': load_start, 'load_end': os.getloadavg()[0], 'total_s': time.perf_counter() - start}
    os.makedirs(args.output_dir, exist_ok=True)
    path = os.path.join(args.output_dir, 'atlas.md')
    with open(path, 'w', encoding='utf-8') as f:
        f.write(page(sections, meta))
    print(f'wrote {path} ({meta["total_s"]:.0f} s)', file=sys.stderr)


def _scene(scene, args, executor, run_options):
    """Fade one scene's grid over its seeds, draw it; returns its markdown section."""
    from asagao_ros import ensemble
    config = scene_config(scene, args.params_file)
    ni, no = getattr(args, f'{scene}_grid') or args.grid
    seeds = seed_count(config, args.seeds)
    gammas_inner = grid_values(ni, *args.gamma_inner_range)
    gammas_outer = grid_values(no, *args.gamma_outer_range)
    tasks = atlas_tasks(config, gammas_inner, gammas_outer, args.end_hours, seeds)
    end_h = config.fade_duration_h if args.end_hours is None else args.end_hours
    print(f'{scene}: {ni} x {no} cells x {seeds} seeds ({config.solver})', file=sys.stderr,
          flush=True)
    results, stats = sweep.run(tasks, executor=executor, **run_options)
    results = ensemble.describe_results(config, results)
    cells = [results[k:k + seeds] for k in range(0, len(results), seeds)]
    image = f'atlas-{scene}.png'
    picture(config, gammas_inner, gammas_outer, cells,
            os.path.join(args.output_dir, 'img', image), end_h)
    for k, members in enumerate(cells):
        s = cell_summary(members)
        label = tasks[k * seeds].label.rsplit(' seed', 1)[0]
        print(f'{label}: ' + (s['error'] if 'error' in s else
              f"curl {s['curl_mean_deg']:.1f} +- {s['curl_sd_deg']:.1f} deg, aperture "
              f"{s['aperture_mean']:.3f} +- {s['aperture_sd']:.3f}, "
              f"{s['self_intersections']} crossings, {s['inverted_cells']} inverted, "
              f"{s['wall_s']:.1f} s"), flush=True)
    return scene_section(config, gammas_inner, gammas_outer, cells, stats, image, end_h)


if __name__ == '__main__':
    main()
