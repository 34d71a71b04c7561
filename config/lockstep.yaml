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
