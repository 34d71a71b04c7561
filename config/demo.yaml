# The main job (scripts/demo): start at 0.5 rad; the demo profile moves to 45 deg, holds,
# runs a faded sine about 45 deg and returns (about 10 s).
hydraulic_plant:
  ros__parameters:
    initial_angle: 0.5

reference_generator:
  ros__parameters:
    offset: 0.5
    amplitude: 0.285
