# The paper's mass uncertainty, heavier side: every link and the payload (165 -> 214.5 kg,
# its inertia with it) 30 % heavier than the controller's model.
fjrc_sim:
  ros__parameters:
    plant:
      link_inertia_scale: 1.3
      payload_mass_kg: 214.5
      stiffness_scale: 1.0
      damping_scale: 1.0
fjrc_controller:
  ros__parameters:
    law: ct_hinf
