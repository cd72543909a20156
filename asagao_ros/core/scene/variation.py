"""Natural variation: a seeded imperfection of the bloom that picks the fade's branch.

The assembled bloom is five-fold symmetric to round-off, and the fade buckles it from a
saddle: which petal rolls where is then decided by round-off, so a 10x tighter solve, a
longer long step or another CPU can land on another rest state. A real morning glory is
not symmetric either; its petals differ by percents. So each spring's bloom rest length
is multiplied by ``1 + variation * u`` with ``u`` drawn uniform in [-1, 1], independently
per spring, from a generator seeded by ``seed`` (NumPy's PCG64, stable across NumPy
versions for a given seed). The bloom is then relaxed with those rest lengths, so the
perturbed flower starts at rest, and the wilt multiplies the same perturbed lengths.

Why rest lengths, per spring: a perturbation of the rest state's own quantity is one the
solver cannot undo (a perturbed position would be relaxed away at the first long step);
independent draws project onto every buckling mode, so no petal pattern is preferred by
the form itself; and it is the form whose ensembles were first seen to tell settings
apart (issue 24's probe, 2 %). ``variation = 0`` is the exact symmetric flower: every
factor is exactly 1.0, so the run is bit-identical to the one without variation.
"""
import numpy as np

# The largest amplitude allowed: beyond ~10 % a rest length is no longer "a petal that
# differs by percents", and the pillar's layer contraction (12 % at the rim) is of that size.
MAX_VARIATION = 0.1


def rest_length_factors(spring_count, variation, seed):
    """Factors [-] of ``spring_count`` bloom rest lengths: ``1 + variation * u``, u uniform
    in [-1, 1] from ``numpy.random.default_rng(seed)``; all exactly 1.0 for variation 0.

    The same (spring_count, variation, seed) always give the same factors, so a seed
    names one flower."""
    if not 0.0 <= variation <= MAX_VARIATION:
        raise ValueError(f'variation must be in [0, {MAX_VARIATION}], got {variation!r}')
    if variation == 0.0:
        return np.ones(spring_count)
    u = np.random.default_rng(int(seed)).uniform(-1.0, 1.0, spring_count)
    return 1.0 + variation * u
