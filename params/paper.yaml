# PRESET paper: the paper's model and cost cuts (2.5): tips tested first, the axis window,
# the lower half fixed. Deviation: tau_s 0.4 ms instead of the paper's 1 ms, which is above
# the exponential integrator's stability bound for these springs in SI units (0.547 ms).
# Testing only the tips until the first contact lets the rest of the rim fold in
# unchecked (nodes end inside the petal), and node-face collision cannot see an edge
# passing through a face (thousands of exact self-intersections by 5 h); with the natural
# variation its long steps from 2.5 h run to the short-step cap (msg_docs/limits.md).
# Cost and accuracy: msg_docs/performance.md, msg_docs/tradeoff.md.
/**:
  ros__parameters:
    # Scene and resolution (read-only: set here, before the node starts)
    scene: 'flower'
    sections: 20
    membrane_columns: 3
    pillar_count: 5
    # Geometry and mass (paper Table 1-2; read-only)
    pillar_height_m: 0.06
    base_radius_m: 0.005
    width_base_m: 0.004
    width_tip_m: 0.002
    thickness_base_m: 0.003
    thickness_tip_m: 0.002
    node_mass_kg: 5.0e-06
    # Spring constants [N/m] (paper Table 2; read-only)
    k_pillar_along: 500.0
    k_pillar_across: 300.0
    k_pillar_diagonal: 200.0
    k_membrane_along: 3.0
    k_membrane_across: 3.0
    k_membrane_diagonal: 3.0
    # Bloom shape (not in the paper; read-only)
    bloom_outer_contraction: 0.12
    bloom_profile_exponent: 1.0
    # Natural variation (not in the paper; read-only): rest lengths x (1 + variation u), u in [-1, 1]
    variation: 0.02
    seed: 0
    # Wilting: gammas change while running, the schedule on ~/reset
    gamma_inner: 0.7
    gamma_outer: 0.05
    fade_duration_h: 5.0
    decay_rate_a: -5.0
    between_weight: 0.5
    # Dynamics and numerics (paper Table 3; tau_s below the paper's 1 ms, which is unstable in SI units)
    gravity_mps2: 9.8
    alpha: 20.0
    tau_s: 0.0004
    delta_x_m: 1.0e-06
    long_step_h: 0.5
    max_short_steps: 200000
    # Node: frame, publishing and the time mapping (5 h of plant time in 60 s)
    frame_id: 'asagao'
    publish_rate_hz: 10.0
    plant_hours_per_second: 0.08333333333333333
    end_time_h: 5.0
    max_short_steps_per_frame: 25
    # Speed knobs of this preset
    solver: 'dynamics'
    collision_scope: 'tips_first'
    axis_window: true
    fix_lower_half: true
