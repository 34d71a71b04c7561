# Lockstep (simulated time): the plant publishes /clock and advances one period per answered
# sample; every other node runs on that clock.  Combine with config/dualjoint.yaml:
#   scripts/start_system.sh --params-file config/dualjoint.yaml --params-file config/lockstep.yaml
/**:
  ros__parameters:
    use_sim_time: true

hydraulic_plant:
  ros__parameters:
    use_sim_time: false
    lockstep: true

# One reference point per plant sample: the controller waits for the point of each sample's
# stamp, so the run repeats sample for sample.
reference_generator:
  ros__parameters:
    rate_hz: 500.0
