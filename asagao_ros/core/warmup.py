"""Compile every Numba kernel of the core once, so later starts load them from the cache.

    python -m asagao_ros.core.warmup [--params-file FILE ...] [--quiet]

The kernels are compiled on their first call, for the argument types of that call, and
cached on disk (``cache=True``). :func:`warm` therefore runs a tiny scene of each kind
(one pillar, a flower with short pillars) through every path a node, the renderer or a
bench takes: the bloom relaxation, a long step of each solver (``dynamics``,
``newton``, the latter with banded and with sparse factors) played in slices by the :class:`~.player.Player`, a gamma
change (the stability bound), and every measure (energy, residual, the audit's crossings,
inverted cells and curl, penetrations, wilt, the shape descriptors). The tiny scenes bloom
in a temporary folder, so they leave nothing in the bloom cache. With ``configs`` it then
builds those scenes too, which stores their bent pillars in the bloom cache
(:func:`.model.bloom_cache_dir`) where the first real start finds them.

ROS-free; the Makefile calls it after installing the package.
"""
import argparse
import contextlib
import dataclasses
import os
import sys
import tempfile
import time

from .newton import solver as newton
from . import parameters
from .descriptors import describe
from .player import Player
from .model import bloom_cache_key, build_model
from .simulation import SOLVERS, SimConfig, Simulation

# A tiny scene of each kind: D = 4 sections, one membrane column. The kernels' argument
# types do not depend on the sizes, so these compile exactly what the real scenes run.
TINY_SCENES = (
    {'scene': 'pillar', 'sections': 4},
    {'scene': 'flower', 'sections': 4, 'membrane_columns': 1},
)
# Work per long step of a tiny scene: enough to enter every kernel (contact lists, line
# search, a Newton solve), far from a converged fade.
TINY_STEPS = 40
TINY_STEPS_PER_FRAME = 20


@contextlib.contextmanager
def _scratch_bloom_cache():
    """ASAGAO_CACHE_DIR pointed at a temporary folder for the duration."""
    before = os.environ.get('ASAGAO_CACHE_DIR')
    with tempfile.TemporaryDirectory(prefix='asagao-warmup-') as folder:
        os.environ['ASAGAO_CACHE_DIR'] = folder
        try:
            yield
        finally:
            if before is None:
                os.environ.pop('ASAGAO_CACHE_DIR', None)
            else:
                os.environ['ASAGAO_CACHE_DIR'] = before


@contextlib.contextmanager
def _sparse_newton(cfg):
    """A Simulation of ``cfg`` whose Newton solves factor every Hessian as a sparse
    matrix, for the duration.

    A real scene takes the sparse branch (:func:`.newton.solver._block_triplets` and
    :mod:`.block_cholesky`) only with more than ``BAND_WIDEN_MAX_DOF`` DOFs and a petal
    curled onto itself, which no tiny scene reaches in a few iterations; this one's
    Newton problem admits no band (bandwidth -1) and no widening, so that branch compiles
    with the argument types the real one has.
    """
    model = build_model(cfg)
    problem = dataclasses.replace(model.fading.rest_problem, bandwidth=-1)
    fading = dataclasses.replace(model.fading, rest_problem=problem)
    sim = Simulation(model=dataclasses.replace(model, fading=fading))
    band_max = newton.BAND_WIDEN_MAX_DOF
    newton.BAND_WIDEN_MAX_DOF = -1
    try:
        yield sim
    finally:
        newton.BAND_WIDEN_MAX_DOF = band_max


def _exercise(sim):
    """Every path of a built scene: a long step played in slices, a gamma change, then
    each measure."""
    player = Player(sim, steps_per_frame=TINY_STEPS_PER_FRAME, max_short_steps=TINY_STEPS)
    player.advance(sim.config.long_step_h)
    while not player.settled:
        player.frame()
    # A new limit contraction: the stability bound's power iteration runs again.
    sim.set_gammas(gamma_inner=0.5 * sim.config.gamma_inner)
    sim.long_step(max_short_steps=TINY_STEPS_PER_FRAME)
    sim.energy()
    sim.residual_force()
    sim.self_intersections()
    sim.inverted_cells()
    sim.penetrations()
    sim.node_wilt()
    sim.tip_metrics()
    describe(sim.model, sim.state)   # the shape descriptors (/diagnostics, benches)


def warm(configs=(), *, log=None):
    """Compile (or load from the cache) every kernel of the core, then build ``configs``.

    ``configs``: :class:`SimConfig` objects whose scenes should be ready to start (their
    bent pillars end up in the bloom cache). ``log``: a callable taking one line of text,
    or None for silence. Returns the wall time [s] of each part, ``{name: seconds}``.
    """
    say = log or (lambda text: None)
    times = {}
    with _scratch_bloom_cache():
        for shape in TINY_SCENES:
            for solver in SOLVERS:
                begin = time.perf_counter()
                # The paper's cuts (tips first, axis window) and the audited crossings
                # are the same kernels with other values: no extra compile.
                _exercise(Simulation(SimConfig(solver=solver, **shape)))
                name = f"{shape['scene']}/{solver}"
                times[name] = time.perf_counter() - begin
                say(f'warm-up: {name} kernels ready in {times[name]:.1f} s')
        begin = time.perf_counter()
        with _sparse_newton(SimConfig(solver='newton', **TINY_SCENES[0])) as sim:
            _exercise(sim)
        times['sparse newton'] = time.perf_counter() - begin
        say(f"warm-up: sparse newton kernels ready in {times['sparse newton']:.1f} s")
    for index, cfg in enumerate(configs):
        begin = time.perf_counter()
        Simulation(cfg)
        name = f'scene {index + 1} ({cfg.scene}, D {cfg.sections})'
        times[name] = time.perf_counter() - begin
        say(f'warm-up: {name} built in {times[name]:.1f} s')
    return times


def config_from_params_file(path):
    """The SimConfig of a ROS 2 params file: the ``ros__parameters`` of its ``/**`` key and
    of every node section (a garden's flowers share one bloom), applied to the defaults;
    names that are not core fields (ROS, player, topic settings) are ignored. One config
    per section, as a list."""
    import yaml
    with open(path, encoding='utf-8') as f:
        doc = yaml.safe_load(f) or {}
    shared = dict((doc.get('/**') or {}).get('ros__parameters') or {})
    sections = [body.get('ros__parameters') or {} for node, body in doc.items()
                if node != '/**' and isinstance(body, dict)]
    configs = []
    for own in sections or [{}]:
        values = dict(shared)
        values.update(own)
        configs.append(parameters.config_from_values(values))
    return configs


def main(argv=None):
    """Command line: warm the kernels and build the scenes of ``--params-file`` files."""
    parser = argparse.ArgumentParser(prog='python -m asagao_ros.core.warmup',
                                     description=__doc__.split('\n\n')[0])
    parser.add_argument('--params-file', action='append', default=[], metavar='FILE',
                        help='also build this params file\'s scene (repeatable), so its '
                             'bloom is cached')
    parser.add_argument('--quiet', action='store_true', help='print only the total')
    args = parser.parse_args(argv)
    # One scene per distinct bloom: configs that differ only in what the fade does (gammas,
    # solver, rates) share their bent pillar.
    configs = {}
    for path in args.params_file:
        for cfg in config_from_params_file(path):
            configs.setdefault(bloom_cache_key(cfg), cfg)
    configs = list(configs.values())
    begin = time.perf_counter()
    warm(configs, log=None if args.quiet else lambda text: print(text, flush=True))
    print(f'warm-up: Numba kernels compiled or loaded, {len(configs)} scene(s) built, '
          f'{time.perf_counter() - begin:.1f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
