# fjrc-sim: the flexible-joint plant of equations (1)-(2) (src/fjrc_sim/simulator.py).
# The robot itself (URDF, payload, drives) comes from robot.yaml; scenarios override plant.*.
# The divergence bounds (a run stops when the plant leaves them) are robot.plausibility.* there.
fjrc_sim:
  ros__parameters:
    # lockstep: each accepted command advances one control period (deterministic, as fast as
    # the loop goes); realtime: a wall-clock timer at the control rate, last command held.
    mode: lockstep
    control_period_s: 0.001       # s, > 0
    # s, a whole number of control periods: sim time between /clock messages. The states carry
    # their own stamps and the controller computes on those; /clock only drives the ROS time of
    # the use_sim_time nodes (their timers, the trajectory's start time, the stale-state check).
    # Each /clock message costs every such node a callback, so not every period (docs/performance.md).
    clock_period_s: 0.01
    # RK4 sub-steps per control period; 0 = the fewest that keep the damping RK4 adds to the
    # stiffest elastic mode of the simulated plant below auto_substeps_max_damping_ratio
    # (3 for the nominal 165 kg plant, 7 with no payload: see fjrc-sim --print-modes).
    substeps: 0
    # > 0: the damping ratio RK4 may add to the stiffest mode; 1e-5 is 1/20 or less of the
    # lightest physical modal damping ratio of the 165 kg plants (2e-4 to 5e-4 over the workspace)
    auto_substeps_max_damping_ratio: 1.0e-5
    # compiled: each period is one call into C++ (fjrc_kernel, built from kernel/): RK4 on
    # Pinocchio's ABA; numpy: the same RK4 as numpy and pinocchio.aba calls, the reference the
    # compiled one is tested against (tests/test_kernel.py).
    # fjrc_sim.plant.time_advance times both.
    integrator_implementation: compiled
    # start at rest here, springs wound so that K (theta - q) = G(q): the first point of the
    # default reference (config/trajectory.yaml), so the controller starts without an error
    initial_q_rad: [-0.262635, 0.361993, -0.133238, 0.0, -1.075565, 0.262635]
    plant:
      # the "true" plant = the nominal model scaled (the paper's 30 % uncertainty); the
      # controller never sees these
      # > 0, on a link's mass and rotational inertia (its centre of mass stays): one number for
      # every link, or a list of 6, one per URDF link (link_1..link_6, the link each joint moves);
      # the payload is not a link: payload_mass_kg scales it
      link_inertia_scale: 1.0
      payload_mass_kg: 165.0   # kg, >= 0; its inertia about its centre of mass scales with it
      # m, 3 numbers (flange frame, any sign): added to robot.payload.com_from_flange_m (robot.yaml)
      payload_com_offset_m: [0.0, 0.0, 0.0]
      stiffness_scale: 1.0     # > 0, one number or a list of 6
      damping_scale: 1.0       # >= 0, one number or a list of 6
    friction:
      # motor-side friction of each axis, unknown to the controller, in link-side units
      # (src/fjrc_sim/friction.py): tau_f(w) = (Fc + (Fs - Fc) exp(-(w / ws)^2)) tanh(w / w_eps) + Fv w,
      # w = theta'. Each per-axis value is one number or a list of 6 (joint_1..joint_6); all zero =
      # no friction term at all. Friction can raise the RK4 sub-steps: substeps: 0 takes at least
      # max over axes of Fs / (w_eps J) x control_period_s / 0.3 (fjrc-sim --print-modes tells).
      coulomb_nm: 0.0                 # Fc, Nm, >= 0: the sliding level
      static_nm: 0.0                  # Fs, Nm, >= coulomb_nm on every axis: the breakaway level
      stribeck_velocity_rad_s: 0.05   # ws, rad/s, > 0: how fast Fs falls to Fc
      viscous_nm_s_per_rad: 0.0       # Fv, Nm s/rad, >= 0: on top of the robot's motor damping D
      # w_eps, rad/s, > 0, one number: the smooth sign's width; below breakaway a motor creeps at
      # about w_eps atanh(tau / Fs), and the smaller it is the more sub-steps friction needs
      sign_velocity_rad_s: 1.0e-4
    # s, > 0, realtime mode: with no command for this long (wall time) the drives hold the motors
    command_timeout_s: 0.05
    # 0-99, realtime mode: SCHED_FIFO priority of the node's threads (0 = normal scheduling), as
    # ros2_control's controller manager takes 50 for its loop (docs/performance.md: what it buys).
    # Not in lockstep: that loop computes flat out and would take a CPU from everything else.
    # The process needs the right to it, else it warns once and runs at normal priority: an rtprio
    # limit of at least this for the user ("<user> - rtprio 99" in /etc/security/limits.conf, then
    # log in again; `ulimit -r` shows it) or CAP_SYS_NICE (a container: --cap-add=SYS_NICE).
    realtime_thread_priority: 50
    latency:
      # s, from 100 control periods to 60 s, realtime mode: the rolling window of the command-age
      # figures (fjrc_msgs_bridge.runtime.latency): per period, the age of the command in force
      # (periods since the state it answers) and whether a fresh one arrived, on
      # /fjrc_sim/command_latency; over the window, the 99th percentile and the periods without a
      # fresh command, on /diagnostics. Lockstep measures nothing: there every age is 0.
      window_s: 1.0
    # SCHED_BATCH and cpu_affinity: as in controller.yaml (fjrc-run --loop-cpu sets both); in
    # realtime mode realtime_thread_priority replaces the batch policy
    batch_scheduling: false
    hold:
      # motor-side position hold plus gravity through the springs (simulator.py docstring)
      bandwidth_hz: 10.0       # Hz, > 0
      damping_ratio: 1.0       # > 0
    # s, >= 0: stop with exit code 0 at this sim time; 0 = run until stopped
    duration_s: 0.0
    # s, > 0 (wall time), lockstep mode: a state no command answered for this long is published again
    lockstep_republish_period_s: 0.1
    diagnostics_period_s: 1.0  # s, > 0: period of the counters on /diagnostics
    # whole control periods, >= 0: the command computed from the state at period k is applied
    # during period k + this (the drives apply G(initial_q_rad) until the first one comes out);
    # 0 = the period right after the state it answers (simulator.py docstring)
    actuation_delay_periods: 0
    drive:
      # what each axis's drive enforces whatever the commands (src/fjrc_sim/drive.py), after the
      # actuation delay and the torque saturation. Per-axis values: one number or a list of 6
      # (joint_1..joint_6); 0 = that limit off on that axis.
      # Nm/s, >= 0: the applied torque changes by at most this x control_period_s per period.
      # Default: each axis's torque limit (robot.yaml) per 1 ms period, as a drive's current loop
      # slews full scale within a period. The largest step per period of the ideal runs (6 scenarios
      # x 4 laws) is [4.8, 3885, 7977, 2.7, 513, 0.3] Nm (J2, J3, J5: the supervisor's switches
      # between hold and tracking); the practical condition's ct_hinf steps joint_6 by 490 Nm per
      # period (median): 200 Nm per period there lags the wrist loop into oscillation.
      torque_rate_limit_nm_per_s: [1.2e+7, 2.0e+7, 1.0e+7, 2.0e+6, 2.0e+6, 1.0e+6]
      # Nm, >= 0, below robot.plausibility.torque_limit_factor x the torque limit (the divergence
      # bound): |K (theta - q)| of the true plant beyond this trips the axis into its protective
      # hold (the motor hold of hold.*, toward where its motor was at the trip). 1.9 x the torque
      # limits of robot.yaml: above the 1.8 x of a wrist stopped from 2 rad/s by the hold and of a
      # realtime loop losing half its commands, below the divergence bound by about one torque
      # limit (the overshoot after a trip) and still below it at a torque_limit_factor of 2; the
      # ideal runs peak at 0.38 x this (J3).
      gearbox_torque_limit_nm: [22800.0, 38000.0, 19000.0, 3800.0, 3800.0, 1900.0]
      # in (0, 1): a held axis recovers only with |K (theta - q)| below this x its gearbox limit,
      gearbox_recovery_fraction: 0.5
      # Nm, > 0 on every axis with a gearbox limit: ... and with commands unsaturated and within
      # this of the hold torque it applies. A quarter of the torque limits: a controller's own hold
      # (its model's gravity, its own motor targets) is within it, a command swinging over the
      # torque range is not ...
      recovery_command_tolerance_nm: [3000.0, 5000.0, 2500.0, 500.0, 500.0, 250.0]
      # periods, integer >= 1: ... both for this many periods in a row
      recovery_periods: 50
    sensors:
      # what the drives report on /joint_states and /motor_states (src/fjrc_sim/sensors.py); the
      # true state goes to /sim/true_joint_states and /sim/true_motor_states. Defaults: exact.
      # counts per motor revolution, integer >= 0, at the motor shaft (one count moves theta by
      # 2 pi / (counts x robot.drives.gear_ratio)); 0 = exact
      motor_encoder_counts_per_rev: 0
      link_encoder_counts_per_rev: 0   # counts per link revolution, integer >= 0; 0 = exact
      # counts rms, >= 0: Gaussian noise added before rounding to whole counts; > 0 needs both
      # encoders quantized (counts > 0)
      noise_rms_counts: 0.0
      noise_seed: 0                    # integer >= 0, seeds numpy.random.default_rng for the noise
      # exact: the plant's velocities; drive_estimate: backward difference of each encoder's
      # positions over control_period_s through a first-order low-pass at velocity_cutoff_hz
      velocity: exact
      velocity_cutoff_hz: 250.0        # Hz, > 0, drive_estimate only
