# Plant = the controller's nominal model: 165 kg payload, nominal inertias, stiffness, damping.
fjrc_sim:
  ros__parameters:
    plant:
      link_inertia_scale: 1.0
      payload_mass_kg: 165.0
      stiffness_scale: 1.0
      damping_scale: 1.0
fjrc_controller:
  ros__parameters:
    law: ct_hinf
