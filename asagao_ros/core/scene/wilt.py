"""Wilting schedule: the rest-length contraction f(t) of paper 2.4 (2).

The paper writes f(t) = gamma * exp(a t) + (1 - gamma), a = -5, f(0) = 1, f -> 1 - gamma.
It does not state the unit of t. With t in hours, 99 % of the contraction would be done
after the first hour, yet the paper's Tables 4-5 show work growing until 5 h; so t here is
plant time normalised by the fade duration (t = hours / fade_duration_h, default 5 h).
Both ``fade_duration_h`` and ``decay_rate_a`` are parameters.

The same curve is the solution of the first-order relaxation

    df/dt = a (f - (1 - gamma)),  f(0) = 1,

and that is how it is kept: a gamma change in mid-run re-anchors the relaxation at the
current value of f, so rest lengths never jump; f then relaxes toward the new limit
1 - gamma with the same rate. With gamma constant it is exactly the paper's curve.
"""
import math
from dataclasses import dataclass


@dataclass
class LayerSchedule:
    """One layer's contraction f(t) as an anchored exponential relaxation.

    ``anchor_h`` [h] plant time of the last re-anchoring, ``anchor_f`` [-] f at that time,
    ``gamma`` [-] the limit contraction (f -> 1 - gamma).
    """

    gamma: float
    anchor_h: float = 0.0
    anchor_f: float = 1.0

    def value(self, hours, fade_duration_h, decay_rate_a):
        """Rest-length factor f [-] at plant time ``hours`` [h]."""
        t = (hours - self.anchor_h) / fade_duration_h
        limit = 1.0 - self.gamma
        return limit + (self.anchor_f - limit) * math.exp(decay_rate_a * t)

    def set_gamma(self, gamma, hours, fade_duration_h, decay_rate_a):
        """Change gamma at plant time ``hours`` [h] without a jump in f."""
        self.anchor_f = self.value(hours, fade_duration_h, decay_rate_a)
        self.anchor_h = hours
        self.gamma = gamma


class WiltSchedule:
    """Inner and outer contraction schedules (gamma_i > gamma_o rolls the rim inward).

    Springs between the layers take the blend ``w f_inner + (1 - w) f_outer`` with
    ``w = between_weight`` (default 0.5, the mean): the paper does not say how the
    through-thickness and layer-crossing springs contract.
    """

    def __init__(self, gamma_inner, gamma_outer, *, fade_duration_h=5.0, decay_rate_a=-5.0,
                 between_weight=0.5):
        if fade_duration_h <= 0:
            raise ValueError(f'fade_duration_h must be > 0 h, got {fade_duration_h}')
        if decay_rate_a >= 0:
            raise ValueError(f'decay_rate_a must be < 0 (f decays toward 1 - gamma), got {decay_rate_a}')
        self.fade_duration_h = float(fade_duration_h)
        self.decay_rate_a = float(decay_rate_a)
        self.between_weight = float(between_weight)
        self.inner = LayerSchedule(float(gamma_inner))
        self.outer = LayerSchedule(float(gamma_outer))

    def factors(self, hours):
        """(f_inner, f_outer, f_between) [-] at plant time ``hours`` [h]."""
        fi = self.inner.value(hours, self.fade_duration_h, self.decay_rate_a)
        fo = self.outer.value(hours, self.fade_duration_h, self.decay_rate_a)
        w = self.between_weight
        return fi, fo, w * fi + (1.0 - w) * fo

    def set_gammas(self, hours, *, gamma_inner=None, gamma_outer=None):
        """Change either gamma at plant time ``hours`` [h]; f stays continuous."""
        if gamma_inner is not None:
            self.inner.set_gamma(float(gamma_inner), hours, self.fade_duration_h, self.decay_rate_a)
        if gamma_outer is not None:
            self.outer.set_gamma(float(gamma_outer), hours, self.fade_duration_h, self.decay_rate_a)


def paper_contraction(hours, gamma, *, fade_duration_h=5.0, decay_rate_a=-5.0):
    """The paper's closed form f = gamma exp(a t) + 1 - gamma, t = hours / fade_duration_h."""
    return gamma * math.exp(decay_rate_a * hours / fade_duration_h) + (1.0 - gamma)
