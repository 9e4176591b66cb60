# Empty gripper: the controller's model assumes the rated 165 kg payload, the plant carries none.
fjrc_sim:
  ros__parameters:
    plant:
      link_inertia_scale: 1.0
      payload_mass_kg: 0.0
      stiffness_scale: 1.0
      damping_scale: 1.0
fjrc_controller:
  ros__parameters:
    law: ct_hinf
