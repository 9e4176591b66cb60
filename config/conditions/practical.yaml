# The practical condition: the plant as a drive cabinet of this robot class measures and drives
# it. Layered after each node's own files and before the scenario's
# (fjrc_controller/experiment/scenario.py), so it composes with any scenario of config/scenarios/.
# The keys and their models: config/simulator.yaml (sensors.*, friction.*, actuation_delay_periods).
fjrc_sim:
  ros__parameters:
    sensors:
      # counts per motor revolution: a typical absolute motor encoder of this robot class (2^20);
      # the link-side resolution of theta is 2 pi / (counts x gear ratio)
      motor_encoder_counts_per_rev: 1048576
      # counts per link revolution: the secondary (link-side) encoder (2^22)
      link_encoder_counts_per_rev: 4194304
      # Gaussian, RMS in counts, added before the reading is rounded to whole counts
      noise_rms_counts: 0.5
      # the drives' velocity: the backward difference of the quantized positions over the control
      # period, through a first-order low-pass of this cut-off (half the 1 kHz control rate)
      velocity: drive_estimate
      velocity_cutoff_hz: 500.0
    # the command computed from the state of period k drives period k + 1: a controller that
    # answers within its period, its command applied at the next period's start
    actuation_delay_periods: 1
    friction:
      # Nm, link side: about 2 % of each axis's peak torque on the default path
      # ([1348, 7175, 3662, 114, 156, 20.5] Nm: fjrc-report, nominal, ct_hinf)
      coulomb_nm: [30.0, 150.0, 75.0, 3.0, 3.0, 0.5]
      # Nm, 1.5 x the Coulomb level: breakaway above sliding friction
      static_nm: [45.0, 225.0, 112.5, 4.5, 4.5, 0.75]
      # rad/s: the Stribeck velocity, where the static excess has decayed to 1/e
      stribeck_velocity_rad_s: 0.05
      # Nm s/rad: 5 % of the motor damping D of config/robot.yaml ([800, 800, 500, 60, 60, 25]),
      # the viscous part the controller's model does not know
      viscous_nm_s_per_rad: [40.0, 40.0, 25.0, 3.0, 3.0, 1.25]
      # rad/s: the width of the smooth sign tanh(w / w_eps)
      sign_velocity_rad_s: 1.0e-4
# The controller's parameters for this condition: its own model of the friction (compensated at the
# reference's velocity, supervisor.py), and the gains scripts/search_gains.py chose for this
# condition (every law tuned by the same method; config/controller.yaml keeps the ideal ones).
fjrc_controller:
  ros__parameters:
    # Hz: the controller's low-pass on the measured link velocity, one for every law (the coarse link
    # encoder's difference quotient is the noisiest signal a law gets); chosen by scripts/search_gains.py
    link_velocity_cutoff_hz: 50.0
    friction_compensation:
      # the controller's friction model is 20 % low on the Coulomb and static levels and has no
      # viscous part (the plant's is 5 % of D): what an identification on another unit gives
      coulomb_nm: [24.0, 120.0, 60.0, 2.4, 2.4, 0.4]
      static_nm: [36.0, 180.0, 90.0, 3.6, 3.6, 0.6]
      stribeck_velocity_rad_s: 0.05
      viscous_nm_s_per_rad: 0.0
      sign_velocity_rad_s: 0.001
    # the gains scripts/search_gains.py chose for this condition, per law (ideal ones: controller.yaml)
    ct_hinf:
      lambda1_per_s: [60.0, 60.0, 60.0, 60.0, 60.0, 60.0]
      lambda2_per_s2: [900.0, 900.0, 900.0, 900.0, 900.0, 900.0]
      elastic_kd_per_s: [600.0, 250.0, 600.0, 280.0, 280.0, 120.0]
    ct_rigid:
      lambda1_per_s: [2.0, 1.0, 2.0, 1.0, 1.0, 1.0]
      lambda2_per_s2: [1.0, 0.25, 1.0, 0.25, 0.25, 0.25]
      s_gain_nm_s_per_rad: [4.98, 984.0, 2.54, 43.6, 45.6, 21.2]
    pd_gravity:
      stiffness_nm_per_rad: [500000.0, 312500.0, 781200.0, 12500.0, 125000.0, 62500.0]
      damping_nm_s_per_rad: [16940.0, 67760.0, 51840.0, 5184.0, 5184.0, 155.5]
    singular_perturbation:
      lambda1_per_s: [60.0, 60.0, 60.0, 60.0, 60.0, 60.0]
      lambda2_per_s2: [900.0, 900.0, 900.0, 900.0, 900.0, 900.0]
      fast_damping_nm_s_per_rad: [96800.0, 67760.0, 25920.0, 3629.0, 1296.0, 972.0]
