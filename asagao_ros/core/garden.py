"""A garden: N flowers at given base positions in one frame (no ROS here).

Every flower is its own :class:`~asagao_ros.core.simulation.Simulation` with its own
:class:`~asagao_ros.core.scene.state.State` (positions, velocities, rest lengths, wilt schedule,
collision lists), so it can fade with its own gammas and be published as its own Marker
(``marker_id(k)``). What does not change is one :class:`~asagao_ros.core.model.Model`,
built once and shared by all of them (topology, spring tables, the bent pillar, the
assembled flower settled under gravity, the tau bound). Each flower's positions are in
its own frame (base at the origin, axis +z); ``world_positions(k)`` adds the base position.

What is modelled: each flower by itself. Fixed parts are never stepped (a Simulation steps
only its free nodes; with ``fix_lower_half`` the tube is fixed). No contact is tested
between two flowers: that is exact while their bounding spheres are apart, and the garden
refuses positions whose spheres overlap (ValueError naming the pair). The bounding sphere
of a flower is taken at the bloom around the middle of its axis; the fade only shrinks the
flower (the rim rolls inward), and ``overlapping_pairs()`` rechecks it at any time.
"""
import math

import numpy as np

from .model import build_model
from .simulation import SimConfig, Simulation


def bounding_sphere(positions):
    """(centre [3] m, radius m) of the nodes ``positions`` [N, 3] around the middle of
    their axis-aligned box: a cheap sphere that contains every node."""
    lo = positions.min(axis=0)
    hi = positions.max(axis=0)
    centre = 0.5 * (lo + hi)
    radius = float(np.max(np.linalg.norm(positions - centre, axis=1)))
    return centre, radius


class Garden:
    """N flowers of one configuration at base positions ``positions`` [N, 3] m.

    ``config`` a :class:`SimConfig` (any scene), ``marker_id_base`` the Marker id of the
    first flower (flower k publishes ``marker_id_base + k``).
    """

    def __init__(self, config=None, positions=((0.0, 0.0, 0.0),), *, marker_id_base=0):
        cfg = config or SimConfig()
        base = np.asarray(positions, dtype=float)
        if base.ndim != 2 or base.shape[1] != 3 or base.shape[0] < 1:
            raise ValueError(f'positions must be [N, 3] with N >= 1, got shape {base.shape}')
        if not np.all(np.isfinite(base)):
            raise ValueError('positions must be finite')
        self.config = cfg
        self.base_positions = base
        self.marker_id_base = int(marker_id_base)
        # Each flower its own seed (seed + k), so no two are the same plant; without
        # variation they are one flower, so they share one model.
        first = Simulation(cfg)
        self.flowers = [first] + [
            Simulation(flower_config(cfg, k)) if cfg.variation else Simulation(cfg, model=first.model)
            for k in range(1, base.shape[0])]
        centre, radius = bounding_sphere(first.bloom_positions)
        self._sphere_centre_local = centre
        self._sphere_radius = radius
        pairs = self.overlapping_pairs(at_bloom=True)
        if pairs:
            a, b = pairs[0]
            gap = float(np.linalg.norm(base[a] - base[b]))
            raise ValueError(
                f'flowers {a} and {b} stand {gap:.4g} m apart, closer than the sum of their '
                f'bounding spheres ({2 * radius:.4g} m): contact between flowers is not '
                'modelled, so their petals must not be able to touch')
        self.last_reports = []

    # ----- layout -------------------------------------------------------------------
    def __len__(self):
        return len(self.flowers)

    @property
    def node_count(self):
        """Nodes of all flowers."""
        return sum(f.topology.node_count for f in self.flowers)

    @property
    def free_node_count(self):
        """Nodes that are stepped (fixed parts are never stepped)."""
        return sum(int(f.free_nodes.shape[0]) for f in self.flowers)

    def marker_id(self, k):
        """The Marker id of flower ``k``."""
        return self.marker_id_base + int(k)

    def world_positions(self, k):
        """Node positions [N, 3] m of flower ``k`` in the garden's frame."""
        return self.flowers[k].positions + self.base_positions[k]

    def bounding_spheres(self, *, at_bloom=False):
        """[(centre [3] m, radius m)] per flower in the garden's frame."""
        out = []
        for k, flower in enumerate(self.flowers):
            if at_bloom:
                centre = self._sphere_centre_local + self.base_positions[k]
                out.append((centre, self._sphere_radius))
            else:
                centre, radius = bounding_sphere(flower.positions)
                out.append((centre + self.base_positions[k], radius))
        return out

    def overlapping_pairs(self, *, at_bloom=False):
        """Pairs (a, b) of flowers whose bounding spheres overlap (then contact between
        them could happen and is not modelled)."""
        spheres = self.bounding_spheres(at_bloom=at_bloom)
        pairs = []
        for a in range(len(spheres)):
            for b in range(a + 1, len(spheres)):
                gap = np.linalg.norm(spheres[a][0] - spheres[b][0])
                if gap <= spheres[a][1] + spheres[b][1]:
                    pairs.append((a, b))
        return pairs

    # ----- stepping -----------------------------------------------------------------
    def long_step(self, hours=None, *, max_short_steps=None):
        """Advance every flower by one long step (``hours`` [h], default the config's) with
        the configuration's solver, at most ``max_short_steps`` short steps or iterations
        each (default the config's). Returns the per-flower reports (also kept as
        ``last_reports``)."""
        self.last_reports = [flower.long_step(hours, max_short_steps=max_short_steps)
                             for flower in self.flowers]
        return self.last_reports

    def set_gammas(self, k, *, gamma_inner=None, gamma_outer=None):
        """Change flower ``k``'s contraction limits (see ``Simulation.set_gammas``)."""
        self.flowers[k].set_gammas(gamma_inner=gamma_inner, gamma_outer=gamma_outer)

    def reset(self):
        """Every flower back to its start (the bloom, or the bud)."""
        for flower in self.flowers:
            flower.reset()

    def penetrations(self):
        """Per flower: nodes inside the petal material (the core's static check)."""
        return [flower.penetrations() for flower in self.flowers]


def flower_config(config, k):
    """The configuration of a garden's flower ``k``: ``config`` with seed ``seed + k``
    (wrapped into [0, 2^31)), its own natural variation."""
    return config.replace(seed=(config.seed + k) % 2**31)


def spacing_m(config=None):
    """The smallest distance [m] between two flower bases on flat ground for which their
    bounding spheres are apart (for laying out a garden)."""
    _, radius = bounding_sphere(build_model(config or SimConfig()).bloom_positions)
    return 2.0 * radius * (1.0 + 1e-9) + math.ulp(radius)
