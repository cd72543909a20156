"""Fingerprint the presets' fades, to prove a refactor changes no result.

    python bench/fingerprint.py [--presets flower fast live paper] [--end-hours H]
                                [--max-short-steps N] [--save FILE] [--against FILE]

For each preset (``params/<name>.yaml``) it fades the scene and prints the SHA-1 of the
node positions [m] and rest lengths [m] after every long step, bytes as computed. Two
commits whose fingerprints match are bit-identical on those fades at every long step.
``--save`` writes the fingerprints as JSON; ``--against`` compares with a saved file and
exits 1 on the first long step that differs. ``--end-hours`` and ``--max-short-steps``
shorten the paper's own method, whose delta_x rule never rests on a varied flower (every
long step runs to its cap). No ROS involved.
"""
import argparse
import hashlib
import json
import sys
import time

import _common  # noqa: F401  (the repository on sys.path)

DEFAULT_PRESETS = ('flower', 'fast', 'live', 'paper')


def fingerprint(name, *, end_hours=None, max_short_steps=None):
    """``[sha1 of the bloom, sha1 after long step 1, ...]`` for ``params/<name>.yaml``."""
    from asagao_ros.core import Simulation
    overrides = {} if max_short_steps is None else {'max_short_steps': max_short_steps}
    cfg = _common.scene_config(params_file=_common.params_path(name), **overrides)
    sim = Simulation(cfg)
    end = cfg.fade_duration_h if end_hours is None else end_hours

    def digest():
        h = hashlib.sha1(sim.positions.tobytes())
        h.update(sim.state.spring_rest.tobytes())
        return h.hexdigest()

    prints = [digest()]
    while sim.plant_time_h < end - 1e-9:
        sim.long_step()
        prints.append(digest())
    return prints


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--presets', nargs='+', default=list(DEFAULT_PRESETS))
    parser.add_argument('--end-hours', type=float, help='fade only this long [h]')
    parser.add_argument('--max-short-steps', type=int,
                        help='cap on short steps (iterations) per long step')
    parser.add_argument('--save', metavar='FILE', help='write the fingerprints as JSON')
    parser.add_argument('--against', metavar='FILE', help='compare with saved fingerprints')
    args = parser.parse_args(argv)
    result = {}
    for name in args.presets:
        start = time.perf_counter()
        result[name] = fingerprint(name, end_hours=args.end_hours,
                                   max_short_steps=args.max_short_steps)
        print(f'{name}: {len(result[name]) - 1} long steps, '
              f'{time.perf_counter() - start:.1f} s, last {result[name][-1][:12]}',
              flush=True)
    if args.save:
        with open(args.save, 'w', encoding='utf-8') as f:
            json.dump(result, f, indent=1)
    if args.against:
        with open(args.against, encoding='utf-8') as f:
            saved = json.load(f)
        for name, prints in result.items():
            if name not in saved:
                print(f'{name}: not in {args.against}')
                return 1
            for k, (a, b) in enumerate(zip(prints, saved[name])):
                if a != b:
                    print(f'{name}: differs at long step {k}')
                    return 1
            if len(prints) != len(saved[name]):
                print(f'{name}: {len(prints)} long steps against {len(saved[name])}')
                return 1
        print('bit-identical at every long step')
    return 0


if __name__ == '__main__':
    sys.exit(main())
