# Controller node fjrc_controller: the law, its gains (src/fjrc_controller/control/gains.py, laws.py) and the
# supervisor (src/fjrc_controller/control/supervisor.py). Per-joint lists are joint_1..joint_6; a single
# number applies to every joint. scripts/tune_gains.py prints the closed loop's margins with these
# gains over the scenarios of config/scenarios/ (docs/design.md gives the reasons for the values).
fjrc_controller:
  ros__parameters:
    # sim time from the simulator's /clock: the watchdog compares state stamps with it
    use_sim_time: true
    # ct_hinf | ct_rigid | pd_gravity | singular_perturbation, or a law class of your own as
    # package.module:ClassName (importable: installed or on PYTHONPATH), which reads its own
    # parameters under its own prefix (the ControlLaw protocol in src/fjrc_controller/control/laws.py;
    # example: tests/support/constant_gravity_law.py). The built-in laws' gains below are checked
    # whichever law is chosen.
    law: ct_hinf
    control_period_s: 0.001       # s, > 0: the period the law is discretised for
    publish_internals: true       # publish /effort_controller/internals every tick
    diagnostics_period_s: 1.0     # s, > 0: period of the counters on /diagnostics
    # s, >= 0 (wall time): the longest a starting controller waits for the latched reference (and
    # for its command publisher to match) before it answers states. Meanwhile the loop waits
    # (lockstep) or the drives hold the motors (realtime). A controller restarted mid-run that gives
    # up before the reference arrives holds an arm that may still be moving along it.
    startup_wait_s: 5.0
    # 0-99: SCHED_FIFO priority of the node's threads once the simulator says its loop is realtime
    # (latched on /fjrc_sim/mode), 0 = never: a realtime loop gets it without configuring the
    # controller, and the node starts at once, at thread_priority, whatever the loop. Back to
    # thread_priority if the simulator says lockstep (a restart in another mode). The pace of the
    # states cannot tell: a lockstep loop can run at about real time. The process needs the right
    # to it, else it warns once and runs at normal priority: an rtprio limit of at least this for
    # the user ("<user> - rtprio 99" in /etc/security/limits.conf, then log in again; `ulimit -r`
    # shows it) or CAP_SYS_NICE (a container: --cap-add=SYS_NICE).
    realtime_thread_priority: 50
    # 0-99: SCHED_FIFO priority the node takes at start whatever the loop, 0 = normal scheduling:
    # for a drive that does not say its mode. Not for lockstep, where the node computes flat out
    # with the simulator and would take a CPU from the rest.
    thread_priority: 0
    latency:
      # s, from 100 control periods to 60 s: the rolling window of the latency figures
      # (fjrc_msgs_bridge.runtime.latency.StateAge) of a loop the simulator does not say is
      # lockstep: per tick, the state's age when its command goes out and the computation time
      # on /effort_controller/latency; over the window, the 99th percentile and the missed
      # periods (skipped states, late answers) on /diagnostics.
      window_s: 1.0
    # SCHED_BATCH for the node's threads: woken by a state, they do not preempt the thread running
    # on their CPU (fjrc_msgs_bridge.runtime.scheduling.ThreadPlacement). With cpu_affinity: [n] (the
    # CPUs the threads may use; absent: any, as ros2_control's controller_manager parameter) and
    # the simulator on the same CPU, a lockstep loop over processes runs in turn on one CPU:
    # fjrc-run --loop-cpu n sets both for both nodes. A thread_priority replaces the policy.
    batch_scheduling: false
    watchdog:
      # a state older than this many control periods (against /clock) is stale: the arm is held
      stale_after_periods: 5
      # rad, > 0: tracking-error stop (supervisor.py): a joint this far from its reference while
      # tracking holds the arm until a new reference; the run metrics' STOPPED mark reads it. It
      # catches a law that runs away slowly inside the simulator's divergence bounds.
      max_tracking_error_rad: 0.05
    hold:
      # motor-side PD of the hold command, Nm/rad and Nm s/rad, > 0 (gravity compensation at the
      # hold position): a 10 Hz critically damped motor loop, J (2 pi 10)^2 and 2 J (2 pi 10) with
      # the drives' J, as the simulator's own drive hold; it tolerates 1 to 3 periods of command
      # latency (tests/test_supervisor.py).
      stiffness_nm_per_rad: [9.55e+5, 9.55e+5, 5.12e+5, 5.12e+4, 5.12e+4, 1.92e+4]
      damping_nm_s_per_rad: [3.04e+4, 3.04e+4, 1.63e+4, 1629.0, 1629.0, 611.0]

    # The supervisor's latency-tolerant mode (src/fjrc_controller/control/latency_mode.py): on the
    # loop's actuation latency (the age in periods of the command in force at the drives, as they
    # report it on /fjrc_sim/command_latency), its 99th percentile over latency.window_s, it tracks
    # with the law's gains above (normal), with the law on the gains of its block here
    # (latency_tolerant), or holds the arm (hold_latency). Lockstep measures no latency: normal.
    latency_tolerant:
      enabled: true          # false: the law's gains whatever the latency
      # s, > 0: how long the latency must stay at or below a mode's way back before it is taken
      # (hysteresis: a latency hovering at a threshold does not switch the gains back and forth)
      leave_after_s: 0.5
      # Per built-in law, whole periods >= 0 (tests/test_latency_mode.py checks them against
      # fjrc_controller.control.margins.delay_margin of the gains, 8 configurations along the
      # default path, exact velocities):
      #   enter_above_periods: p99 above this: the tolerant gains. The delay margin of the law's
      #     gains above on the nominal and the payload_0kg plants, the smaller (at least 0).
      #   leave_below_periods: p99 at or below this for leave_after_s: the law's gains again
      #     (<= enter_above_periods; absent: enter_above_periods).
      #   hold_above_periods: p99 of the fresh commands' ages above this: the hold. The delay
      #     margin of the tolerant gains on the nominal plant (>= enter_above_periods).
      # and any of the law's own keys, which replace its value for the tolerant gains.
      ct_hinf:
        enter_above_periods: 0
        hold_above_periods: 6
        # the configuration-independent robust term -W N^(q) s (scheduled_bandwidth_rad_per_s
        # above) and a weaker damping of the elastic modes, 1/s: delay margin 6 periods
        robust_term: scheduled
        elastic_kd_per_s: [150.0, 125.0, 105.0, 80.0, 80.0, 160.0]
      ct_rigid:
        # its gains above tolerate 10 periods and more on the nominal plant: the same gains
        enter_above_periods: 0
        hold_above_periods: 10
      pd_gravity:
        enter_above_periods: 0
        hold_above_periods: 6
        # 8, 3, 5, 5, 3, 3 Hz motor loops J w^2, damping ratios 0.7 (0.5 on joint 4, 0.25 on
        # joint 6) 2 zeta J w, with the drives' J: delay margin 6 periods
        stiffness_nm_per_rad: [6.11e+5, 8.6e+4, 1.28e+5, 1.28e+4, 4.6e+3, 1.73e+3]
        damping_nm_s_per_rad: [1.7e+4, 6390.0, 5700.0, 407.0, 342.0, 45.8]
      singular_perturbation:
        enter_above_periods: 0
        hold_above_periods: 6
        # a 20 rad/s link-error pair on joint 1, fast damping 0.1 to 0.35 of the above: delay
        # margin 6 periods
        lambda1_per_s: [40.0, 60.0, 60.0, 60.0, 60.0, 60.0]
        lambda2_per_s2: [400.0, 900.0, 900.0, 900.0, 900.0, 900.0]
        fast_damping_nm_s_per_rad: [9680.0, 19360.0, 18144.0, 1814.4, 1814.4, 777.6]

    # rad s, > 0: |Int(e)| clamp per joint (anti-windup); the scenarios need at most 4e-4 rad s
    integral_limit_rad_s: 0.005
    # The controller's model of the drives' friction (the simulator's friction.* formula, its own
    # values), added at the reference's velocity while tracking, for every law (supervisor.py). All 0
    # (the default): none. Each one number or a list of 6, link-side units.
    # Hz, >= 0: first-order low-pass on the measured link velocity before the law (supervisor.py);
    # 0 = none, the law gets the velocity as the drives report it
    link_velocity_cutoff_hz: 0.0
    friction_compensation:
      coulomb_nm: 0.0                # Nm, >= 0
      static_nm: 0.0                 # Nm, >= coulomb_nm
      stribeck_velocity_rad_s: 0.05  # rad/s, > 0
      viscous_nm_s_per_rad: 0.0      # Nm s/rad, >= 0
      sign_velocity_rad_s: 0.001     # rad/s, > 0: width of the smooth sign tanh(w / this), one number

    ct_hinf:
      # 1/s and 1/s^2, > 0: e'' + L1 e' + L2 e = 0 on s = 0 (here a critically damped 30 rad/s pair)
      lambda1_per_s: 60.0
      lambda2_per_s2: 900.0
      # 1/s, >= 0: K^-1 J^ Kd e_r', the damping of the elastic modes, per joint
      elastic_kd_per_s: [300.0, 250.0, 300.0, 400.0, 400.0, 800.0]
      # 1/s, >= 0: K^-1 D^ Kp e_r as the paper writes it (docs/design.md: why it stays small)
      elastic_kp_per_s: 10.0
      # certificate: (16) with the LMI's constant P (the paper's design); scheduled:
      # P(q) = R^T R N^(q) W N^(q), i.e. tau_ro = -W N^(q) s with W = scheduled_bandwidth_rad_per_s
      # (not covered by the LMI certificate)
      robust_term: certificate
      scheduled_bandwidth_rad_per_s: [20.0, 20.0, 10.0, 20.0, 20.0, 80.0]   # rad/s, > 0
      # compiled: a tick is one call into C++ (fjrc_kernel.CtHinfLaw: CRBA, Coriolis, gravity and
      # the solve on Pinocchio); numpy: the law as numpy and pinocchio calls, the reference the
      # compiled one is tested against (tests/test_laws.py)
      implementation: compiled

    ct_rigid:
      # computed torque on the rigid model (springs ignored): link feedback to the motor torque is
      # non-collocated and destabilises the elastic modes at any useful gain (docs/design.md)
      lambda1_per_s: [2.0, 1.0, 2.0, 1.0, 1.0, 1.0]
      lambda2_per_s2: [1.0, 0.25, 1.0, 0.25, 0.25, 0.25]
      s_gain_nm_s_per_rad: [249.0, 246.0, 127.0, 10.9, 11.4, 5.3]

    singular_perturbation:
      # the rigid law on the slow time scale plus fast damping of the springs' deflection rate
      lambda1_per_s: 60.0
      lambda2_per_s2: 900.0
      s_gain_nm_s_per_rad: [12440.0, 24580.0, 12650.0, 1090.0, 1140.0, 850.0]
      # fast damping Kf (q' - theta'): 400 J^ (800 J^ on joint 6), Nm s/rad
      fast_damping_nm_s_per_rad: [96800.0, 96800.0, 51840.0, 5184.0, 5184.0, 3888.0]

    pd_gravity:
      # motor-side PD to the reference with gravity compensation, Nm/rad and Nm s/rad
      stiffness_nm_per_rad: [8.0e+6, 5.0e+6, 1.25e+7, 2.0e+5, 2.0e+6, 1.0e+6]
      damping_nm_s_per_rad: [48400.0, 96800.0, 51840.0, 1296.0, 2592.0, 7776.0]
