"""The rest-state solver's two path-neutral savings, each against its absence, side by side.

    python bench/broad_phase.py [--hours 5] [--repeats 5] [--json]

1. Candidate lists kept node by node (``contact.CandidateLists``: only the pairs of
   elements holding a node that left its reach are found again) against whole rebuilds
   whenever any node leaves it (``PARTIAL_UPDATE_MAX_FRACTION`` = 0). Every contact query
   of the default flower fade (gamma_i 0.7, gamma_o 0.05) is recorded once, then replayed
   through both, interleaved, ``--repeats`` rounds: broad phase plus contact filter.
2. Shifts proven too small by a refused factorization skipped (``newton.INDEFINITE_MARGIN``
   0.5) against all tried (0): the whole fade twice per round, interleaved; the
   factorizations counted and the positions of every long step compared bit for bit.

Medians of the rounds, and the ratio within each round (the machine is shared). No ROS.
"""
import argparse
import json
import statistics
import time

import numpy as np

import _common  # noqa: E402,F401  (the benches' set-up: the repository on sys.path)

from asagao_ros.core import SimConfig, Simulation
from asagao_ros.core.linalg import block_cholesky
from asagao_ros.core.newton import contact, solver as newton  # noqa: E402


def fade(hours, record=None):
    """The default flower fade to ``hours``: (stepping wall s, positions per long step,
    factorizations). ``record``: a list that receives every contact query's (x, dx)."""
    counted = [0]
    solve_shifted = block_cholesky.BlockMatrix.solve_shifted
    reachable = contact.CandidateLists.reachable

    def counting(self, shift, rhs):
        counted[0] += 1
        return solve_shifted(self, shift, rhs)

    def recording(self, x, dx):
        record.append((x.copy(), dx.copy()))
        return reachable(self, x, dx)

    block_cholesky.BlockMatrix.solve_shifted = counting
    if record is not None:
        contact.CandidateLists.reachable = recording
    try:
        sim = Simulation(SimConfig(scene='flower'))
        wall, positions = 0.0, []
        while sim.plant_time_h < hours - 1e-9:
            wall += sim.long_step().wall_s
            positions.append(sim.positions.copy())
    finally:
        block_cholesky.BlockMatrix.solve_shifted = solve_shifted
        contact.CandidateLists.reachable = reachable
    return wall, positions, counted[0]


def replay(problem, queries, whole):
    """Seconds to answer the recorded queries with one list (as one solve keeps it),
    rebuilt whole (``whole``) or node by node; and its (builds, updates)."""
    saved = contact.PARTIAL_UPDATE_MAX_FRACTION
    contact.PARTIAL_UPDATE_MAX_FRACTION = 0.0 if whole else saved
    try:
        lists = contact.CandidateLists(problem.mesh, problem.free_mask,
                                       SimConfig().barrier_distance_m)
        start = time.perf_counter()
        for x, dx in queries:
            lists.reachable(x, dx)
        return time.perf_counter() - start, (lists.builds, lists.updates)
    finally:
        contact.PARTIAL_UPDATE_MAX_FRACTION = saved


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--hours', type=float, default=5.0, help='plant time [h]')
    parser.add_argument('--repeats', type=int, default=5)
    parser.add_argument('--json', action='store_true')
    args = parser.parse_args()

    queries = []
    fade(min(args.hours, 0.5))            # compiles the kernels
    fade(args.hours, record=queries)
    problem = Simulation(SimConfig(scene='flower')).rest_problem
    replay(problem, queries[:20], True)
    lists = {'whole': [], 'node_by_node': []}
    counts = {}
    for _ in range(args.repeats):
        for name in lists:
            seconds, counts[name] = replay(problem, queries, name == 'whole')
            lists[name].append(seconds)
    rounds = max(1, min(3, args.repeats))
    fades = {'all_tried': [], 'skipped': []}
    factorizations, positions = {}, {}
    saved = newton.INDEFINITE_MARGIN
    try:
        for _ in range(rounds):
            for name in fades:
                newton.INDEFINITE_MARGIN = 0.0 if name == 'all_tried' else saved
                wall, positions[name], factorizations[name] = fade(args.hours)
                fades[name].append(wall)
    finally:
        newton.INDEFINITE_MARGIN = saved
    same = all(np.array_equal(a, b) for a, b in zip(positions['all_tried'],
                                                     positions['skipped']))
    result = dict(
        cpu=_common.cpu_name(), hours=args.hours, queries=len(queries),
        lists=dict(whole_s=statistics.median(lists['whole']),
                   node_by_node_s=statistics.median(lists['node_by_node']),
                   ratio=statistics.median(w / n for w, n in zip(lists['whole'],
                                                                 lists['node_by_node'])),
                   whole_builds=counts['whole'][0],
                   node_by_node_builds_updates=list(counts['node_by_node'])),
        factorizations=dict(all_tried=factorizations['all_tried'],
                            skipped=factorizations['skipped'],
                            all_tried_s=statistics.median(fades['all_tried']),
                            skipped_s=statistics.median(fades['skipped']),
                            ratio=statistics.median(a / s for a, s in zip(fades['all_tried'],
                                                                          fades['skipped'])),
                            bit_identical=same))
    if args.json:
        print(json.dumps(result, indent=2))
        return
    r, f = result['lists'], result['factorizations']
    print(f"{result['cpu']}, flower fade to {args.hours:g} h, {len(queries)} contact queries")
    print(f"lists: whole rebuilds {r['whole_s']:.2f} s ({r['whole_builds']} builds), node by "
          f"node {r['node_by_node_s']:.2f} s ({r['node_by_node_builds_updates'][0]} builds, "
          f"{r['node_by_node_builds_updates'][1]} updates): {r['ratio']:.2f}x "
          f"(median of {args.repeats})")
    print(f"factorizations: all shifts tried {f['all_tried']} ({f['all_tried_s']:.2f} s), "
          f"proven failures skipped {f['skipped']} ({f['skipped_s']:.2f} s): {f['ratio']:.2f}x "
          f"(median of {rounds}), positions bit-identical: {same}")


if __name__ == '__main__':
    main()
