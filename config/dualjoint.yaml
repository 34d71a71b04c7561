# Defaults of every dualjoint_ros node (the nodes also start without this file).
# Load with: --ros-args --params-file config/dualjoint.yaml
# Geometry [estimate] is shared by the plant, the fusion and the allocator.
/**:
  ros__parameters:
    geometry.psi: 1.5707963267948966   # rad (90 deg)
    geometry.r: 0.05                   # m
    geometry.k: 0.20                   # m

hydraulic_plant:
  ros__parameters:
    rate_hz: 500.0
    inertia: 0.71                      # kg m^2 [paper]
    viscous_friction: 0.05             # N m s/rad
    coulomb_friction: 0.1              # N m
    force_model: valve_chamber         # valve_chamber | rate_limited
    force_limit: 510.0                 # N [paper]
    refuse_force_above: 1000.0         # N: beyond it a command is refused, not saturated
    sensor.length_noise: 1.0e-5        # m
    sensor.length_quantization: 1.0e-6 # m
    sensor.velocity_noise: 1.0e-3      # m/s
    sensor.force_noise: 0.5            # N
    disturbance.kind: none             # none | constant | step | sine
    disturbance.magnitude: 0.0         # N m
    disturbance.frequency_hz: 1.0
    disturbance.start_time: 0.0        # s
    initial_angle: 0.785               # rad
    seed: 1
    link.drop_fraction: 0.0            # injected loss of force commands
    link.delay: 0.0                    # s, injected delay of force commands
    lockstep: false                    # true: simulated time (see config/lockstep.yaml)
    lockstep_timeout: 5.0              # s (wall)
    lockstep_real_time_factor: 0.0     # lockstep: at most this x real time (0: unpaced)
    input_timeout: 0.05                # s

sensor_fusion:
  ros__parameters:
    velocity_method: length_rates      # length_rates | filtered_difference
    velocity_cutoff_hz: 30.0
    disagreement_threshold: 0.02       # rad
    fault.detect_samples: 5
    fault.recover_samples: 50
    input_timeout: 0.05

joint_controller:
  ros__parameters:
    controller_type: pid               # pd | pid | hinf | mixsyn
    inertia_estimate: 0.71             # kg m^2
    pd.pole: 7.5                       # rad/s
    pid.pole: 5.0                      # rad/s
    hinf.omega_a: 15.0                 # rad/s
    acceleration_feedforward: true
    torque_limit: 40.0                 # N m
    anti_windup.torque_tolerance: 2.0  # N m
    trajectory.max_velocity: 5.0       # rad/s
    trajectory.max_acceleration: 120.0 # rad/s^2
    trajectory.angle_margin: 0.0873    # rad (5 deg inside (0, psi))
    trajectory.rejoin_acceleration: 10.0  # rad/s^2 (blend into a resumed stream; 0: jump)
    mixsyn.bandwidth: 10.0             # rad/s (weights: docs/design/mixsyn.md)
    mixsyn.peak_sensitivity: 2.0
    mixsyn.dc_sensitivity: 0.001
    mixsyn.effort_weight: 0.001        # rad/(N m)
    mixsyn.disturbance_weight: 0.3
    mixsyn.actuator_hz: 50.0           # Hz
    mixsyn.uncertainty_corner_hz: 20.0  # Hz
    mixsyn.inertia_ratio_min: 0.507042  # I/I_hat = 0.36/0.71
    mixsyn.inertia_ratio_max: 3.55     # I/I_hat = 0.71/0.2
    input_timeout: 0.05

force_allocator:
  ros__parameters:
    mode: two_norm                     # two_norm | inf_norm | blend | preload
    blend_weight: 0.5
    preload_force: 0.0                 # N
    force_limit: 510.0                 # N
    failed_actuator: none              # none | actuator_1 | actuator_2
    refuse_torque_above: 200.0         # N m: beyond it a command is refused, not saturated
    input_timeout: 0.05

reference_generator:
  ros__parameters:
    profile: hold                      # hold | step | sine | smooth_move | demo
    offset: 0.785                      # rad
    amplitude: 0.3                     # rad
    frequency_hz: 0.5
    duration: 1.0                      # s
    preview_horizon: 0.0               # s (0: one point per message)
    preview_step: 0.002                # s (the plant period)
    rate_hz: 100.0
