# The paper's mass uncertainty, lighter side: every link and the payload (165 -> 115.5 kg)
# 30 % lighter than the controller's model.
fjrc_sim:
  ros__parameters:
    plant:
      link_inertia_scale: 0.7
      payload_mass_kg: 115.5
      stiffness_scale: 1.0
      damping_scale: 1.0
fjrc_controller:
  ros__parameters:
    law: ct_hinf
