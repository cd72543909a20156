"""From bud to bloom: the opening before the fade (the paper's future work, section 4).

The paper builds the bloom once (2.3): upright pillars (Fig. 3) whose outer springs are
shortened bend open, and membranes are spanned between them. Here that contraction is
applied over plant time instead, through the same solver and contact model as the fade:

* **The bud** is the assembly of the *upright* pillars on the base circle with the
  membranes spanned between them, a closed tube, stress-free (then settled under gravity).
* **The opening** runs over ``bloom_duration_h`` before full bloom: plant time starts at
  ``-bloom_duration_h`` and full bloom is plant time 0, where the fade (2.4) begins as
  before. Every rest length goes from the bud's to the bloom's,
  ``L(t) = L_bud + g(t) (L_bloom - L_bud)``. For the pillars that is the bloom's outer
  contraction growing from 0 to its full value; for the membranes (not given by the paper)
  it is growth from the tube's widths to the funnel's, as petal tissue expands while a
  flower opens. Folding the membranes into the bud instead would need a pleat pattern the
  paper does not give, and would start the day in contact.
* ``g`` is a smoothstep of the opening's time: it starts and ends at zero rate, so the bud
  rests at dawn and the rest lengths arrive at the bloom's without a kink.
* The bloom's lower half is free while it opens (it flares too); it is held from full bloom
  on, as the paper's cut (2.5) holds it in the fade.
* **Colour**: a morning glory's bud is red-purple and turns blue as it opens (its vacuoles'
  pH rises), then fades to purple-pink; the opening maps ``1 - g`` onto the fade's colour
  scale, so the bud shows the faded end of it and the bloom the fresh blue.

The end of the opening is the rest state at the bloom's rest lengths, with the lower half
free: the state the cached bloom (settled by the paper's dynamics) approximates.
"""
import math

import numpy as np

# Where plant time starts: the bloom of the paper (plant time 0), or the closed bud
# (plant time -bloom_duration_h).
START_STATES = ('bloom', 'bud')


def opening_progress(plant_time_h, bloom_duration_h):
    """How far the flower has opened, g [0, 1], at ``plant_time_h`` [h] (full bloom at 0,
    the bud at -``bloom_duration_h`` [h]): 0 at and before the bud, 1 from full bloom on,
    a smoothstep 3 s^2 - 2 s^3 of s = 1 + plant_time_h / bloom_duration_h in between."""
    if not (math.isfinite(bloom_duration_h) and bloom_duration_h > 0):
        raise ValueError(f'bloom_duration_h must be finite and > 0, got {bloom_duration_h!r}')
    s = min(1.0, max(0.0, 1.0 + plant_time_h / bloom_duration_h))
    return s * s * (3.0 - 2.0 * s)


def opening_rest_lengths(bud_rest_m, bloom_rest_m, progress, out=None):
    """Rest lengths [m] at opening progress ``progress`` (g): ``bud_rest_m`` at 0,
    ``bloom_rest_m`` at 1, linear in between; written to ``out`` when given."""
    if out is None:
        out = np.empty_like(bloom_rest_m)
    np.subtract(bloom_rest_m, bud_rest_m, out=out)
    out *= progress
    out += bud_rest_m
    return out


def opening_colour_level(progress):
    """The fade colour scale's level [0, 1] of a flower opened to ``progress``: 1 (the
    red-purple end) at the bud, 0 (the bloom's blue) at full bloom."""
    return 1.0 - float(progress)
