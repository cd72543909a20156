"""Plays a :class:`~asagao_ros.core.simulation.Simulation` frame by frame, by work done.

A frame runs at most ``steps_per_frame`` short steps (or solver iterations), never a
wall-clock budget, so the sequence of states a player goes through depends only on the
configuration and on how many working frames it has run:

* plant time advances in whole long steps of ``long_step_h`` (the config's, read at each
  advance, so a live change applies from the next long step; from a bud,
  ``opening_long_step_h`` until full bloom, the opening's last one ending there), the last
  one shortened to end exactly at ``end_time_h``;
* a long step is relaxed in slices of ``steps_per_frame`` over as many frames as it needs
  (``Simulation.long_step(0.0, ...)`` continues a capped long step), until the core says
  it settled (or stalled), or ``max_short_steps`` of it have run;
* only then may the next long step start, and only once the target plant time (a live
  node's plant clock; an offline render's end of the fade) has passed its start: the mesh
  shows the rest state of the long step the clock is in. A frame with nothing to do is
  idle: it does no work, so waiting for the clock never changes the path, only when a
  state is shown.

The slices are the same in every run on purpose: each entry into the core rebuilds the
collision candidate lists, so slicing by wall time (as the node once did) makes two runs
take different paths. (A live node ends a slice early, at a Newton iteration boundary,
only to apply a request: ``on_iteration``.) ``lag_h`` is how far the target has run past
the plant time of the long step shown (0 while the player keeps up).
"""
import dataclasses
import math

from .simulation import LongStepReport

# Plant times closer than this are the same [h] (sums of long steps are not exact).
TIME_EPS_H = 1e-9


class Player:
    """Steps ``sim`` toward a target plant time, a bounded amount of work per frame.

    ``steps_per_frame``: short steps (or Newton iterations) of one frame, >= 1.
    ``max_short_steps``: cap on one long step's steps over all its frames (default the
    core's ``max_short_steps``, read at each long step). ``end_time_h``: plant time never
    passes it (default: no end). ``on_iteration``: called at every solver iteration
    boundary inside a frame (Newton only); a true return ends the frame's slice there, and
    the next frame continues the long step (a live node hands requests over there).
    """

    def __init__(self, sim, *, steps_per_frame, max_short_steps=None, end_time_h=math.inf,
                 on_iteration=None):
        self.sim = sim
        self.steps_per_frame = int(steps_per_frame)
        if self.steps_per_frame < 1:
            raise ValueError(f'steps_per_frame must be >= 1, got {steps_per_frame!r}')
        self.max_short_steps = max_short_steps
        self.end_time_h = float(end_time_h)
        self.on_iteration = on_iteration
        self.target_h = sim.plant_time_h
        self._reports = []          # the slices of the current long step
        self._done = True           # the current long step has settled (or hit its cap)
        self.frames = 0             # frames that did work

    # ----- state ------------------------------------------------------------------
    @property
    def reached_h(self):
        """Plant time of the long step being shown [h]."""
        return self.sim.plant_time_h

    @property
    def lag_h(self):
        """How far the target is past the plant time reached [h] (>= 0; 0 while the
        player keeps up, as a long step starts when the clock enters it)."""
        return max(0.0, min(self.target_h, self.end_time_h) - self.reached_h)

    @property
    def settled(self):
        """True once the current long step has settled, stalled or hit its cap."""
        return self._done

    @property
    def at_end(self):
        """True once plant time has reached ``end_time_h``."""
        return self.reached_h >= self.end_time_h - TIME_EPS_H

    @property
    def report(self):
        """The current long step so far as one LongStepReport (None before the first)."""
        if not self._reports:
            return None
        return _merge(self._reports, self.sim.plant_time_h, self._cap())

    def set_target(self, plant_time_h):
        """The plant time [h] the player should reach (clamped to ``end_time_h``)."""
        self.target_h = min(float(plant_time_h), self.end_time_h)

    # ----- work -------------------------------------------------------------------
    def frame(self):
        """One frame's work: continue the current long step, or start the next one if
        the target allows. Returns the slice's LongStepReport, or None for an idle frame.
        A non-finite state raises FloatingPointError (from the core)."""
        if not self._done:
            return self._slice(0.0)
        hours = self._next_step_h()
        if hours is None:
            return None
        return self.advance(hours)

    def advance(self, hours):
        """Start a long step of ``hours`` [h] now (whatever the target) and run its first
        slice; a long step still relaxing is left where it is. Returns the slice's report."""
        self._reports = []
        self._done = False
        self.target_h = max(self.target_h, self.sim.plant_time_h + hours)
        return self._slice(hours)

    def _next_step_h(self):
        if self.at_end:
            return None
        # long_step_h, or the opening's (which ends at full bloom, where the fade begins).
        hours = min(self.sim.default_long_step_h(), self.end_time_h - self.reached_h)
        # The long step starts as soon as the clock has entered it, so a change shows at
        # once rather than one long step of clock time later.
        if self.target_h <= self.reached_h + TIME_EPS_H:
            return None
        return hours

    def _cap(self):
        cap = self.sim.config.max_short_steps if self.max_short_steps is None \
            else self.max_short_steps
        return int(cap)

    def _slice(self, hours):
        done_steps = sum(r.short_steps for r in self._reports)
        steps = max(1, min(self.steps_per_frame, self._cap() - done_steps))
        report = self.sim.long_step(hours, max_short_steps=steps,
                                    on_iteration=self.on_iteration)
        self._reports.append(report)
        self.frames += 1
        total = done_steps + report.short_steps
        # A slice that ran no step cannot make progress either (a converged solver).
        self._done = (report.settled or report.stalled or report.short_steps == 0
                      or total >= self._cap())
        return report


def _merge(reports, plant_time_h, cap):
    """The slices of one long step as one report (counts summed, the end from the last)."""
    last = reports[-1]
    steps = sum(r.short_steps for r in reports)
    return dataclasses.replace(
        last, hours=plant_time_h, short_steps=steps,
        hit_cap=not last.settled and steps >= cap,
        contacts=sum(r.contacts for r in reports), crossings=sum(r.crossings for r in reports),
        base_contacts=sum(r.base_contacts for r in reports),
        wall_s=sum(r.wall_s for r in reports), rebuilds=sum(r.rebuilds for r in reports))


__all__ = ['Player', 'LongStepReport', 'TIME_EPS_H']
