"""The core's IPC contact (Numba) against IPC Toolkit (ipctk 1.6.1) on the same flower states.

    python bench/contact_peers.py [--repeats 9] [--threads 1] [--ccd-scale 1.0]
                                  [--refresh] [--no-write]

States: the whole flower (default SimConfig: scene 'flower', gamma_inner 0.7) solved by
the Newton rest-state solver (residual 1e-7 N, cap 2000 iterations) after 2 and 3 long
steps, i.e. at plant time 1.0 h and 1.5 h. Each long step takes 10-60 s (more with a
cold Numba cache), so the positions are computed once and cached as .npy files in
``bench/__pycache__/`` under a key made of the configuration's repr (``--refresh``
recomputes them).

Both sides see the same surface: :func:`contact.surface_mesh` of the topology's
triangles gives the vertices, edges and faces; ipctk gets them renumbered to the surface
vertices only (the free ones first) in an ``ipctk.CollisionMesh`` whose rest positions
are the bloom. Ours leaves out every pair whose four nodes are all fixed (the fixed tube
never moves); ipctk gets the same rule through ``make_static_obstacle_filter`` (a pair is
kept when any vertex pair across it has a free vertex: the same "any node moves").
d_hat = ``SimConfig.barrier_distance_m``, kappa = ``SimConfig.barrier_stiffness``.

Operations, each the median of ``--repeats`` calls, ours and theirs alternately in one
process (ours, theirs, ours, ...):

1. broad phase: element boxes grown by d_hat / 2 (ours ``contact.candidate_pairs`` with
   d_hat, theirs ``Candidates.build`` with inflation d_hat / 2, LBVH, its default);
   contact set: the same plus the distance filter d < d_hat (ours ``reachable_pairs`` with
   a zero step, theirs ``NormalCollisions.build``); and, ours only, the Verlet lists the
   solver really builds (``CandidateLists.near``: boxes grown by the 1 mm skin).
2. barrier energy on each side's own active set (``contact.barrier_energy``,
   ``BarrierPotential.__call__``).
3. barrier gradient. Ours has no gradient-only kernel (the solver takes energy, gradient
   and Hessian blocks in one pass); the row times a bench-local Numba loop built from
   ``contact.pair_stencil`` and ``contact.barrier_d1``, i.e. our code without the Hessian.
4. Hessian: ours ``contact.barrier_terms`` (energy, gradient and the exact, unprojected
   12 x 12 block of every active pair, arrays sized by ``active_pair_count`` (the
   solver sizes them by the pair count instead); not assembled: the solver adds the
   blocks to its band itself); theirs
   ``BarrierPotential.hessian`` assembled into a SciPy CSC matrix, without projection
   (NONE) and with per-collision PSD projection (CLAMP, ABS).
5. CCD step for the displacement dx = ``--ccd-scale`` x (x(1.5 h) - x(1.0 h)) from each
   state (the fixed nodes do not move): ours as the solver does it (``candidate_pairs``
   along dx, ``reachable_pairs``, ``ccd_step``) against
   ``ipctk.compute_collision_free_stepsize`` (its broad phase plus Tight-Inclusion CCD,
   its default, and Additive CCD); and the narrow phase alone on one candidate set each
   (ours ``reachable_pairs`` + ``ccd_step``; theirs ``Candidates.compute_collision_free_stepsize``).

Threads: our kernels are serial; ipctk runs on TBB with ``--threads`` (default 1, so the
ratio compares code, not core counts).

Agreement. ipctk's barrier acts on squared distances (``BarrierPotential`` evaluates
kappa b(d^2, d_hat^2), same b, with dmin = 0; read in ipc-toolkit's
``src/ipc/potentials/barrier_potential.cpp``), so per pair

    b_ipctk = -(d^2 - d_hat^2)^2 ln(d^2 / d_hat^2) = 2 (d + d_hat)^2 b_ours(d),

a factor between 2 d_hat^2 and 8 d_hat^2 [m^2] that depends on d: no single scale
converts one total into the other. ipctk also classifies each pair by its closest
features (vertex-vertex, edge-vertex, edge-edge, face-vertex), merges duplicates into one
collision whose ``weight`` counts them (``normal_collisions_builder.cpp``), and
multiplies nearly parallel edge-edge pairs by a mollifier m <= 1. The checks: the sum of
ipctk's weights against our active pair count; E_ours against sum w kappa b_ours(d) over
ipctk's collisions (their distances); ipctk's energy against sum w m kappa b_ipctk(d)
(the conversion above); our gradient and assembled Hessian against ipctk's with our
barrier handed to ipctk as a Python ``ipctk.Barrier`` on squared distances (untimed,
slow; differs only by the mollifier); and the CCD steps, where ours must be <= a
collision-free step (``is_step_collision_free`` at our step).

Writes the tables to ``msg_docs/contact_peers.md`` unless ``--no-write``.
"""
import argparse
import hashlib
import math
import os
import platform
import statistics
import sys
import time

import numpy as np
from numba import njit

import _common  # noqa: E402

REPO = _common.REPO

from asagao_ros.core.newton import contact  # noqa: E402
from asagao_ros.core.simulation import SimConfig, Simulation  # noqa: E402

CACHE_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), '__pycache__')
OUT_MD = os.path.join(REPO, 'msg_docs', 'contact_peers.md')
IPCTK_VERSION = '1.6.1'
LONG_STEPS = (2, 3)  # plant time 1.0 h and 1.5 h with the default 0.5 h long step


def state_config():
    """The configuration of the benchmarked states (the brief's Newton flower)."""
    return SimConfig(solver='newton', residual_tolerance_n=1e-7, max_short_steps=2000)


# ----- states ------------------------------------------------------------------------------
def flower_states(refresh=False):
    """Positions [node_count, 3] m after each of LONG_STEPS long steps, and the
    Simulation (for its mesh, free mask and bloom). Cached as .npy under CACHE_DIR."""
    cfg = state_config()
    key = hashlib.sha1(repr(cfg).encode()).hexdigest()[:12]
    paths = {n: os.path.join(CACHE_DIR, f'contact-peers-{key}-step{n}.npy') for n in LONG_STEPS}
    sim = Simulation(cfg)
    states = {}
    if not refresh:
        for n, path in paths.items():
            try:
                x = np.load(path)
            except (OSError, ValueError):
                break
            if x.shape != sim.positions.shape or not np.all(np.isfinite(x)):
                break
            states[n] = x
    if len(states) != len(LONG_STEPS):
        states = {}
        os.makedirs(CACHE_DIR, exist_ok=True)
        for n in range(1, max(LONG_STEPS) + 1):
            start = time.perf_counter()
            report = sim.long_step()
            print(f'# long step {n}: {sim.plant_time_h:.1f} h, {report.short_steps} Newton '
                  f'iterations, residual {report.residual_n:.1e} N, '
                  f'{time.perf_counter() - start:.0f} s', file=sys.stderr, flush=True)
            if n in LONG_STEPS:
                states[n] = sim.positions.copy()
                np.save(paths[n], states[n])
        print(f'# states cached in {CACHE_DIR} (key {key})', file=sys.stderr)
    else:
        print(f'# states from the cache {CACHE_DIR} (key {key}; --refresh recomputes)',
              file=sys.stderr)
    return sim, states


# ----- our side ----------------------------------------------------------------------------
@njit(cache=True)
def barrier_gradient(x, pt, ee, vertices, edges, triangles, d_hat, kappa, grad):
    """Our barrier gradient [N] alone (the first half of ``contact.barrier_terms``):
    kappa b'(d) c_k r / d added to ``grad`` [node_count, 3] for every pair closer than
    d_hat [m]."""
    nodes = np.empty(4, np.int64)
    weights = np.empty(4)
    for kind in range(2):
        pairs = pt if kind == 0 else ee
        for q in range(pairs.shape[0]):
            d = contact.pair_stencil(x, kind, pairs[q, 0], pairs[q, 1], vertices, edges,
                                     triangles, nodes, weights)
            if d >= d_hat or d <= 0.0:
                continue
            rx = ry = rz = 0.0
            for k in range(4):
                rx += weights[k] * x[nodes[k], 0]
                ry += weights[k] * x[nodes[k], 1]
                rz += weights[k] * x[nodes[k], 2]
            g1 = kappa * contact.barrier_d1(d, d_hat) / d
            for k in range(4):
                i = nodes[k]
                grad[i, 0] += g1 * weights[k] * rx
                grad[i, 1] += g1 * weights[k] * ry
                grad[i, 2] += g1 * weights[k] * rz


class Ours:
    """Our contact code on one scene (mesh and free mask of the Newton solver)."""

    def __init__(self, sim, d_hat, kappa):
        self.mesh = sim.rest_problem.mesh
        self.free = sim.rest_problem.free_mask
        self.d_hat, self.kappa = d_hat, kappa

    def broad(self, x):
        return contact.candidate_pairs(x, np.zeros_like(x), self.mesh, self.free, self.d_hat)

    def contact_set(self, x):
        pt, ee = self.broad(x)
        return contact.reachable_pairs(x, np.zeros_like(x), pt, ee, self.mesh, self.d_hat)

    def verlet(self, x):
        return contact.CandidateLists(self.mesh, self.free, self.d_hat).near(x)

    def energy(self, x, pairs):
        v, e, t = self.mesh
        return contact.barrier_energy(x, pairs[0], pairs[1], v, e, t, self.d_hat, self.kappa)

    def gradient(self, x, pairs):
        v, e, t = self.mesh
        grad = np.zeros_like(x)
        barrier_gradient(x, pairs[0], pairs[1], v, e, t, self.d_hat, self.kappa, grad)
        return grad

    def hessian(self, x, pairs):
        """(energy [J], gradient [N], term nodes, 12 x 12 blocks [N/m], active count)."""
        v, e, t = self.mesh
        pt, ee = pairs
        n = contact.active_pair_count(x, pt, ee, v, e, t, self.d_hat)
        grad = np.zeros_like(x)
        nodes = np.zeros((n, 4), np.int64)
        blocks = np.zeros((n, 12, 12))
        energy, active, _ = contact.barrier_terms(x, pt, ee, v, e, t, self.d_hat, self.kappa,
                                                  grad, nodes, blocks)
        return energy, grad, nodes, blocks, active

    def ccd(self, x, dx):
        pt, ee = contact.candidate_pairs(x, dx, self.mesh, self.free, self.d_hat)
        return self.ccd_narrow(x, dx, (pt, ee))

    def ccd_narrow(self, x, dx, candidates):
        v, e, t = self.mesh
        pt, ee = contact.reachable_pairs(x, dx, candidates[0], candidates[1], self.mesh,
                                         self.d_hat)
        return contact.ccd_step(x, dx, pt, ee, v, e, t, contact.CCD_MIN_FRACTION,
                                contact.CCD_MAX_ITERATIONS)


# ----- their side --------------------------------------------------------------------------
class Theirs:
    """ipctk on the same surface, renumbered: surface vertex ``order[l]`` is ipctk's l,
    the free ones first so that the static-obstacle filter drops fixed-only pairs."""

    def __init__(self, ipctk, sim, d_hat, kappa):
        self.ipctk = ipctk
        vertices, edges, triangles = sim.rest_problem.mesh
        free = sim.rest_problem.free_mask
        self.order = np.concatenate([vertices[free[vertices]], vertices[~free[vertices]]])
        local = -np.ones(free.shape[0], np.int64)
        local[self.order] = np.arange(self.order.shape[0])
        self.edges = np.asfortranarray(local[edges], dtype=np.int32)
        self.faces = np.asfortranarray(local[triangles], dtype=np.int32)
        self.cmesh = ipctk.CollisionMesh(np.asfortranarray(sim.bloom_positions[self.order]),
                                         self.edges, self.faces)
        self.cmesh.can_collide = ipctk.make_static_obstacle_filter(
            int(np.count_nonzero(free[vertices])))
        self.d_hat, self.kappa = d_hat, kappa
        self.potential = ipctk.BarrierPotential(d_hat, kappa)
        self.broad_phase = ipctk.LBVH()
        self.tight = ipctk.TightInclusionCCD()
        self.additive = ipctk.AdditiveCCD()
        psd = ipctk.PSDProjectionMethod
        self.projections = {'none': psd.NONE, 'clamp': psd.CLAMP, 'abs': psd.ABS}

    def surface(self, x):
        """Our positions [node_count, 3] -> ipctk's vertex matrix [surface, 3] (F order)."""
        return np.asfortranarray(x[self.order])

    def broad(self, x):
        candidates = self.ipctk.Candidates()
        candidates.build(self.cmesh, self.surface(x), 0.5 * self.d_hat, self.broad_phase)
        return candidates

    def contact_set(self, x):
        collisions = self.ipctk.NormalCollisions()
        collisions.build(self.cmesh, self.surface(x), self.d_hat, 0.0, self.broad_phase)
        return collisions

    def energy(self, x, collisions):
        return self.potential(collisions, self.cmesh, self.surface(x))

    def gradient(self, x, collisions):
        return self.potential.gradient(collisions, self.cmesh, self.surface(x))

    def hessian(self, x, collisions, projection='none'):
        return self.potential.hessian(collisions, self.cmesh, self.surface(x),
                                      self.projections[projection])

    def ccd(self, x, dx, narrow):
        v0 = self.surface(x)
        v1 = self.surface(x + dx)
        return self.ipctk.compute_collision_free_stepsize(self.cmesh, v0, v1, 0.0,
                                                          self.broad_phase, narrow)

    def ccd_candidates(self, x, dx):
        candidates = self.ipctk.Candidates()
        candidates.build(self.cmesh, self.surface(x), self.surface(x + dx), 0.5 * self.d_hat,
                         self.broad_phase)
        return candidates

    def ccd_narrow(self, x, dx, candidates):
        return candidates.compute_collision_free_stepsize(
            self.cmesh, self.surface(x), self.surface(x + dx), 0.0, self.tight)

    def collision_free(self, x, dx, narrow):
        """True when no pair touches on the linear step x -> x + dx (ipctk's
        ``is_step_collision_free`` with the narrow phase ``narrow``)."""
        return bool(self.ipctk.is_step_collision_free(
            self.cmesh, self.surface(x), self.surface(x + dx), 0.0, self.broad_phase, narrow))


def our_barrier_for(ipctk):
    """Our barrier b(d) [m^2] written as a function of the squared distance s = d^2 for
    ipctk (its potentials pass d^2 and d_hat^2): f(s) = b(sqrt s), f' = b' / (2 d),
    f'' = (b'' - b' / d) / (4 d^2). For agreement only: a Python callback per pair."""

    class OurBarrier(ipctk.Barrier):
        def __init__(self):
            ipctk.Barrier.__init__(self)  # pybind11: the C++ trampoline needs it

        def __call__(self, s, s_hat):
            return contact.barrier(math.sqrt(s), math.sqrt(s_hat)) if s > 0 else math.inf

        def first_derivative(self, s, s_hat):
            d = math.sqrt(s)
            return contact.barrier_d1(d, math.sqrt(s_hat)) / (2.0 * d) if d > 0 else 0.0

        def second_derivative(self, s, s_hat):
            d = math.sqrt(s)
            if d <= 0:
                return 0.0
            d_hat = math.sqrt(s_hat)
            return (contact.barrier_d2(d, d_hat) - contact.barrier_d1(d, d_hat) / d) / (4.0 * s)

        def units(self, s_hat):
            return s_hat

    return OurBarrier()


# ----- timing -------------------------------------------------------------------------------
def interleaved(pairs, repeats):
    """Median wall [s] of each callable in ``pairs`` {name: (ours, theirs)}: every round
    calls each name's ours then its theirs, so drifts in machine load hit both alike."""
    times = {name: ([], []) for name in pairs}
    for _ in range(repeats):
        for name, fns in pairs.items():
            for side, fn in enumerate(fns):
                if fn is None:
                    continue
                start = time.perf_counter()
                fn()
                times[name][side].append(time.perf_counter() - start)
    return {name: tuple(statistics.median(t) if t else math.nan for t in sides)
            for name, sides in times.items()}


# ----- agreement ---------------------------------------------------------------------------
def collision_table(ipctk, theirs, x, collisions):
    """Per ipctk collision: (weight, distance [m], mollifier, kind) at x."""
    v = theirs.surface(x)
    rows = []
    for kind, items in (('vv', collisions.vv_collisions), ('ev', collisions.ev_collisions),
                        ('ee', collisions.ee_collisions), ('fv', collisions.fv_collisions)):
        for c in items:
            dof = c.dof(v, theirs.edges, theirs.faces)
            rows.append((c.weight, math.sqrt(c.compute_distance(dof)), c.mollifier(dof), kind))
    return rows


def agreement(ipctk, ours, theirs, x, dx):
    """Everything both sides should agree on at state x (see the module docstring)."""
    d_hat, kappa = ours.d_hat, ours.kappa
    pairs = ours.contact_set(x)
    coll = theirs.contact_set(x)
    table = collision_table(ipctk, theirs, x, coll)
    weights = np.array([r[0] for r in table])
    dist = np.array([r[1] for r in table])
    moll = np.array([r[2] for r in table])
    b_ours = np.array([contact.barrier(d, d_hat) for d in dist])
    b_theirs = -(dist ** 2 - d_hat ** 2) ** 2 * np.log(dist ** 2 / d_hat ** 2)
    e_ours = ours.energy(x, pairs)
    e_theirs = theirs.energy(x, coll)
    out = {
        'ours_pt': pairs[0].shape[0], 'ours_ee': pairs[1].shape[0],
        'theirs_collisions': len(table), 'theirs_weight_sum': float(weights.sum()),
        'theirs_kinds': {k: sum(1 for r in table if r[3] == k) for k in ('vv', 'ev', 'ee', 'fv')},
        'mollified': int(np.count_nonzero(moll < 1.0)),
        'e_ours': e_ours, 'e_ours_on_theirs': float(kappa * np.sum(weights * b_ours)),
        'e_theirs': e_theirs,
        'e_theirs_converted': float(kappa * np.sum(weights * moll * b_theirs)),
        'e_theirs_no_mollifier': float(kappa * np.sum(weights * b_theirs)),
        'closest_m': float(dist.min()) if dist.size else math.nan,
    }
    # Gradient and Hessian with our barrier inside ipctk: identical but for the mollifier.
    # Keep the Python barrier alive while ipctk uses it: pybind11 holds only the C++ part.
    barrier = our_barrier_for(ipctk)
    same = ipctk.BarrierPotential(barrier, d_hat, kappa)
    g_theirs = same.gradient(coll, theirs.cmesh, theirs.surface(x)).reshape(-1, 3)
    g_ours = ours.gradient(x, pairs)[theirs.order]
    out['grad_rel'] = float(np.linalg.norm(g_ours - g_theirs) / max(np.linalg.norm(g_ours), 1e-300))
    energy, grad, nodes, blocks, active = ours.hessian(x, pairs)
    h_ours = assemble(nodes[:active], blocks[:active], theirs)
    h_theirs = same.hessian(coll, theirs.cmesh, theirs.surface(x), ipctk.PSDProjectionMethod.NONE)
    out['hess_rel'] = float(sparse_norm(h_ours - h_theirs) / max(sparse_norm(h_ours), 1e-300))
    out['hess_grad_rel'] = float(np.linalg.norm(grad[theirs.order] - g_ours)
                                 / max(np.linalg.norm(g_ours), 1e-300))
    # CCD: ours must not exceed a collision-free step.
    a_ours = ours.ccd(x, dx)
    out['ccd_ours'] = a_ours
    out['ccd_tight'] = theirs.ccd(x, dx, theirs.tight)
    out['ccd_additive'] = theirs.ccd(x, dx, theirs.additive)
    # ipctk's own steps stop short of contact by design (TI: where the distance reaches
    # 0.2 d0, then x 0.8; ACCD: 0.1 d0), so "collision-free" is judged with TI at zero
    # separation and no rescaling: the first time of actual contact.
    exact = ipctk.TightInclusionCCD(1e-6, 10_000_000, 1.0)
    out['ccd_contact'] = theirs.ccd(x, dx, exact)
    out['ccd_ours_free'] = theirs.collision_free(x, a_ours * dx, exact)
    out['full_step_free'] = theirs.collision_free(x, dx, exact)
    out['dx_max_m'] = float(np.max(np.linalg.norm(dx, axis=1)))
    return out


def assemble(nodes, blocks, theirs):
    """Our 12 x 12 blocks as a CSC matrix in ipctk's DOF numbering (3 l + axis)."""
    from scipy.sparse import coo_matrix
    local = -np.ones(int(max(theirs.order.max(), nodes.max(initial=0))) + 1, np.int64)
    local[theirs.order] = np.arange(theirs.order.shape[0])
    dof = (3 * local[nodes][:, :, None] + np.arange(3)).reshape(-1, 12)
    rows = np.repeat(dof, 12, axis=1).ravel()
    cols = np.tile(dof, (1, 12)).ravel()
    n = 3 * theirs.order.shape[0]
    return coo_matrix((blocks.ravel(), (rows, cols)), shape=(n, n)).tocsc()


def sparse_norm(m):
    return math.sqrt(float(m.multiply(m).sum()))


# ----- report -----------------------------------------------------------------------------
def fmt_ms(seconds):
    return '—' if not math.isfinite(seconds) else f'{1e3 * seconds:.3g}'


def fmt_ratio(ours, theirs):
    if not (math.isfinite(ours) and math.isfinite(theirs)) or theirs <= 0:
        return '—'
    return f'{ours / theirs:.2g}'


ROWS = (
    ('broad', '1a broad phase (boxes + d_hat/2)', 'candidate_pairs', 'Candidates.build (LBVH)'),
    ('set', '1b contact set (d < d_hat)', 'candidate_pairs + reachable_pairs',
     'NormalCollisions.build'),
    ('verlet', '1c solver Verlet lists (1 mm skin)', 'CandidateLists.near', '—'),
    ('energy', '2 barrier energy', 'barrier_energy', 'BarrierPotential()'),
    ('gradient', '3 barrier gradient', 'bench loop on pair_stencil', 'BarrierPotential.gradient'),
    ('hess_none', '4a Hessian, exact', 'barrier_terms (E + g + blocks)', 'hessian(NONE), CSC'),
    ('hess_clamp', '4b Hessian, PSD-projected', 'barrier_terms (not projected)',
     'hessian(CLAMP), CSC'),
    ('hess_abs', '4c Hessian, |eig| projected', 'barrier_terms (not projected)',
     'hessian(ABS), CSC'),
    ('ccd_tight', '5a CCD step, broad + narrow', 'candidate_pairs + reachable + ccd_step',
     'compute_collision_free_stepsize (TI)'),
    ('ccd_additive', '5b CCD step, broad + narrow', 'candidate_pairs + reachable + ccd_step',
     'compute_collision_free_stepsize (ACCD)'),
    ('ccd_narrow', '5c CCD narrow phase only', 'reachable + ccd_step',
     'Candidates.compute_collision_free_stepsize (TI)'),
)


def benchmark(ipctk, ours, theirs, x, dx, repeats):
    """Median timings {row: (ours s, theirs s)} at state x."""
    pairs = ours.contact_set(x)
    coll = theirs.contact_set(x)
    our_cand = contact.candidate_pairs(x, dx, ours.mesh, ours.free, ours.d_hat)
    their_cand = theirs.ccd_candidates(x, dx)
    ops = {
        'broad': (lambda: ours.broad(x), lambda: theirs.broad(x)),
        'set': (lambda: ours.contact_set(x), lambda: theirs.contact_set(x)),
        'verlet': (lambda: ours.verlet(x), None),
        'energy': (lambda: ours.energy(x, pairs), lambda: theirs.energy(x, coll)),
        'gradient': (lambda: ours.gradient(x, pairs), lambda: theirs.gradient(x, coll)),
        'hess_none': (lambda: ours.hessian(x, pairs), lambda: theirs.hessian(x, coll, 'none')),
        'hess_clamp': (lambda: ours.hessian(x, pairs), lambda: theirs.hessian(x, coll, 'clamp')),
        'hess_abs': (lambda: ours.hessian(x, pairs), lambda: theirs.hessian(x, coll, 'abs')),
        'ccd_tight': (lambda: ours.ccd(x, dx), lambda: theirs.ccd(x, dx, theirs.tight)),
        'ccd_additive': (lambda: ours.ccd(x, dx), lambda: theirs.ccd(x, dx, theirs.additive)),
        'ccd_narrow': (lambda: ours.ccd_narrow(x, dx, our_cand),
                       lambda: theirs.ccd_narrow(x, dx, their_cand)),
    }
    for fns in ops.values():  # warm-up: Numba compile / cache load, TBB start
        for fn in fns:
            if fn is not None:
                fn()
    counts = {'broad': (sum(p.shape[0] for p in ours.broad(x)),
                        len(their_cand_static(theirs, x))),
              'ccd_narrow': (sum(p.shape[0] for p in our_cand),
                             len(their_cand.ee_candidates) + len(their_cand.fv_candidates)
                             + len(their_cand.ev_candidates) + len(their_cand.vv_candidates))}
    return interleaved(ops, repeats), counts


def their_cand_static(theirs, x):
    c = theirs.broad(x)
    return list(c.ee_candidates) + list(c.fv_candidates) + list(c.ev_candidates) \
        + list(c.vv_candidates)


def render(results, args, command, cpu):
    cfg = state_config()
    lines = [
        '# Contact: our Numba IPC against IPC Toolkit',
        '',
        '<!-- generated by bench/contact_peers.py; do not edit -->',
        '',
        f'Generated by `{command}` ({cpu}; 2 cores '
        f'shared with other work; ipctk {IPCTK_VERSION} on {args.threads} TBB thread(s), '
        'our kernels serial). States: the whole flower, default SimConfig (gamma_i '
        f'{cfg.gamma_inner}), Newton rest state to {cfg.residual_tolerance_n:g} N after '
        f'{" and ".join(str(n) for n in LONG_STEPS)} long steps; d_hat '
        f'{cfg.barrier_distance_m:g} m, kappa {cfg.barrier_stiffness:g} N/m. Same surface '
        '(contact.surface_mesh), same rule for fixed elements (a pair of fixed nodes only '
        'is left out: ours by construction, ipctk by make_static_obstacle_filter). Times: '
        f'median of {args.repeats} calls [ms], ours and theirs alternately in one run. '
        'ipctk\'s times include gathering our positions into its surface vertex matrix '
        '(a few microseconds). Ours/theirs < 1: ours is faster.',
        '',
    ]
    for label, res in results.items():
        t, counts, agree = res['times'], res['counts'], res['agree']
        lines += [f'## {label}', '',
                  '| operation | ours | theirs | ours ms | theirs ms | ours/theirs |',
                  '|---|---|---|---:|---:|---:|']
        for key, name, our_name, their_name in ROWS:
            o, th = t[key]
            lines.append(f'| {name} | {our_name} | {their_name} | {fmt_ms(o)} | '
                         f'{fmt_ms(th)} | {fmt_ratio(o, th)} |')
        kinds = ', '.join(f'{k} {v}' for k, v in agree['theirs_kinds'].items())
        lines += [
            '',
            '| check | ours | ipctk | agrees |',
            '|---|---:|---:|---|',
            f'| broad-phase candidates (boxes + d_hat/2) | {counts["broad"][0]} | '
            f'{counts["broad"][1]} | {yes(counts["broad"][0] == counts["broad"][1])} |',
            f'| active pairs (PT + EE / sum of collision weights) | '
            f'{agree["ours_pt"] + agree["ours_ee"]} ({agree["ours_pt"]} + {agree["ours_ee"]}) | '
            f'{agree["theirs_weight_sum"]:.0f} ({agree["theirs_collisions"]} collisions: '
            f'{kinds}) | {yes(agree["ours_pt"] + agree["ours_ee"] == agree["theirs_weight_sum"])} |',
            f'| energy [J], ours vs our b on ipctk\'s collisions | {agree["e_ours"]:.6e} | '
            f'{agree["e_ours_on_theirs"]:.6e} | {yes(close(agree["e_ours"], agree["e_ours_on_theirs"]))} |',
            f'| energy [J], ipctk vs sum w m kappa 2 (d + d_hat)^2 b_ours(d) | '
            f'{agree["e_theirs_converted"]:.6e} | {agree["e_theirs"]:.6e} | '
            f'{yes(close(agree["e_theirs"], agree["e_theirs_converted"]))} '
            f'({agree["mollified"]} EE pairs mollified; without m: '
            f'{agree["e_theirs_no_mollifier"]:.6e}) |',
            f'| gradient with our barrier in ipctk, relative difference | — | '
            f'{agree["grad_rel"]:.1e} | {yes(agree["grad_rel"] < 1e-6)} |',
            f'| Hessian with our barrier in ipctk, relative Frobenius difference | — | '
            f'{agree["hess_rel"]:.1e} | {yes(agree["hess_rel"] < 1e-4)} (ours by central '
            'differences) |',
            f'| CCD step, dx max {1e3 * agree["dx_max_m"]:.3g} mm (full step collision-free: '
            f'{yes(agree["full_step_free"])}; first contact at {agree["ccd_contact"]:.4g}) | '
            f'{agree["ccd_ours"]:.4g} | TI {agree["ccd_tight"]:.4g}, ACCD '
            f'{agree["ccd_additive"]:.4g} | ours '
            f'{"<= first contact, collision-free" if agree["ccd_ours_free"] and agree["ccd_ours"] <= agree["ccd_contact"] else "NOT collision-free"} |',
            f'| CCD narrow-phase candidates (boxes along dx + d_hat/2) | {counts["ccd_narrow"][0]} '
            f'| {counts["ccd_narrow"][1]} | {yes(counts["ccd_narrow"][0] == counts["ccd_narrow"][1])} |',
            '',
        ]
    lines += [
        'CCD: ipctk\'s steps stop short of contact by design (Tight Inclusion where the '
        'distance reaches 0.2 of its start, then x 0.8; Additive CCD at 0.1 of it); ours '
        'stops where a pair is within 0.1 of its start distance (contact.CCD_MIN_FRACTION). '
        '"First contact": ipctk\'s Tight Inclusion with no separation and no rescaling; ours '
        'is collision-free if it is below that and ipctk finds no contact on the step to it.',
        '',
        'Conversion: ipctk evaluates kappa b(d^2, d_hat^2) with the same b, so its barrier '
        'per pair is 2 (d + d_hat)^2 times ours (between 2 d_hat^2 and 8 d_hat^2 [m^2], '
        'depending on d): the totals cannot be compared by one scale. ipctk also merges '
        'pairs with the same closest features into one collision whose weight counts them, '
        'and multiplies nearly parallel edge-edge pairs by a mollifier m <= 1; ours has '
        'neither. The gradient and Hessian rows pass our barrier to ipctk as a Python '
        '`ipctk.Barrier` on squared distances (untimed).',
        '',
    ]
    return '\n'.join(lines)


def yes(flag):
    return 'yes' if flag else 'no'


def close(a, b, rel=1e-9):
    return abs(a - b) <= rel * max(abs(a), abs(b), 1e-300)


def cpu_name():
    """The CPU's model name (Linux), else what the platform module knows."""
    name = _common.cpu_name()
    return name if name != 'unknown CPU' else (platform.processor() or platform.machine())


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeats', type=int, default=9,
                        help='calls per operation and side (median reported; >= 7)')
    parser.add_argument('--threads', type=int, default=1, help='ipctk TBB threads')
    parser.add_argument('--ccd-scale', type=float, default=1.0,
                        help='dx = scale x (x(1.5 h) - x(1.0 h)) for the CCD rows')
    parser.add_argument('--refresh', action='store_true', help='recompute the cached states')
    parser.add_argument('--no-write', action='store_true',
                        help=f'print only; do not write {os.path.relpath(OUT_MD, REPO)}')
    args = parser.parse_args(argv)
    if args.repeats < 7:
        parser.error('--repeats must be >= 7')
    try:
        import ipctk
    except ImportError as exc:
        sys.exit(f'contact_peers: ipctk is not importable ({exc}). It is a bench-only extra: '
                 'pip install -r .ci/requirements-bench.txt (or make bench-peers) installs '
                 f'ipctk=={IPCTK_VERSION}.')
    version = getattr(ipctk, '__version__', '?')
    if version != IPCTK_VERSION:
        print(f'# warning: ipctk {version}, the pin is {IPCTK_VERSION}', file=sys.stderr)
    ipctk.set_num_threads(args.threads)
    ipctk.set_logger_level(ipctk.LoggerLevel.warn)

    sim, states = flower_states(args.refresh)
    cfg = sim.config
    ours = Ours(sim, cfg.barrier_distance_m, cfg.barrier_stiffness)
    theirs = Theirs(ipctk, sim, cfg.barrier_distance_m, cfg.barrier_stiffness)
    dx = args.ccd_scale * (states[LONG_STEPS[-1]] - states[LONG_STEPS[0]])
    dx[~sim.rest_problem.free_mask] = 0.0
    results = {}
    for n in LONG_STEPS:
        x = states[n]
        label = f'{n * cfg.long_step_h:.1f} h ({n} long steps)'
        times, counts = benchmark(ipctk, ours, theirs, x, dx, args.repeats)
        results[label] = {'times': times, 'counts': counts,
                          'agree': agreement(ipctk, ours, theirs, x, dx)}
    command = 'python bench/contact_peers.py' + ''.join(' ' + a for a in (argv or sys.argv[1:]))
    text = render(results, args, command, cpu_name())
    print(text)
    if not args.no_write:
        with open(OUT_MD, 'w') as f:
            f.write(text)
        print(f'# wrote {os.path.relpath(OUT_MD, REPO)}', file=sys.stderr)


if __name__ == '__main__':
    main()
