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

# An exact reference point for every plant sample: every 20 ms of simulated time the
# generator sends the point now and a 20 ms preview on the plant's 2 ms grid (a tenth of the
# messages of one point per sample).  The controller waits for the point of each sample's
# stamp, so the run repeats sample for sample.  A lockstep plant at another rate needs
# preview_step = its period.
reference_generator:
  ros__parameters:
    rate_hz: 50.0
    preview_horizon: 0.02
    preview_step: 0.002
