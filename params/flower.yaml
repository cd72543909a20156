# The default scene: the whole flower with the paper's parameters (gamma_i 0.7, gamma_o 0.05),
# every long step solved to its rest state (solver: newton, largest net force below 1e-7 N)
# with intersection-free contact (IPC barrier, CCD line search) and cells that cannot
# invert: 0 exact self-intersections and 0 inverted cells at every long step. Its cost:
# msg_docs/performance.md; its accuracy over seeds: msg_docs/tradeoff.md.
# params/day.yaml is this flower's whole day, from the bud.
# The paper's integrator is params/paper.yaml (live.yaml: its cheap live form).
# Every key is a parameter of asagao_sim (msg_docs/asagao_sim.md); floats keep a decimal point.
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
    max_short_steps: 2000
    # Node: frame, publishing and the time mapping (5 h of plant time in 60 s)
    frame_id: 'asagao'
    publish_rate_hz: 10.0
    plant_hours_per_second: 0.08333333333333333
    end_time_h: 5.0
    max_short_steps_per_frame: 1
    # The rest-state solver (Newton) and its contact and cell barriers
    solver: 'newton'
    residual_tolerance_n: 1.0e-07
    barrier_distance_m: 0.0001
    barrier_stiffness: 100.0
    cell_volume_activation: 0.1
    cell_volume_stiffness_pa: 1000000.0
