# The ideal condition: the plant as the controller's model describes it and measured exactly.
# The drives report the exact state (no encoder quantization, no noise, exact velocities), there
# is no friction beyond the motor damping D the controller knows, and each command drives the
# period that follows the state it was computed from (no actuation delay).
# Every default of config/simulator.yaml and config/controller.yaml is already this condition:
# this file changes nothing. Layered after each node's own files and before the scenario's
# (fjrc_controller/experiment/scenario.py), as every condition is.
fjrc_sim:
  ros__parameters: {}
fjrc_controller:
  ros__parameters: {}
