"""Plant time against ROS time: one rule for the live node and the offline renderer.

The fade is quasi-static (the paper's long steps), so plant time is free to run faster
than the wall: ``plant_hours_per_second`` [h/s] hours of plant time pass per second of ROS
time (default 5 h in 60 s). A frame at plant time h [h] is stamped
``start_ns + h / plant_hours_per_second * 1e9``.
"""

DEFAULT_PLANT_HOURS_PER_SECOND = 5.0 / 60.0


def stamp_ns(plant_time_h, *, start_ns, plant_hours_per_second=DEFAULT_PLANT_HOURS_PER_SECOND):
    """ROS time [ns] of the frame at ``plant_time_h`` [h], for a run started at ``start_ns``."""
    if plant_hours_per_second <= 0:
        raise ValueError(f'plant_hours_per_second must be > 0, got {plant_hours_per_second}')
    return int(start_ns + round(plant_time_h / plant_hours_per_second * 1e9))


def plant_hours(elapsed_s, *, plant_hours_per_second=DEFAULT_PLANT_HOURS_PER_SECOND):
    """Plant time [h] reached after ``elapsed_s`` [s] of (unpaused) ROS time."""
    return elapsed_s * plant_hours_per_second
