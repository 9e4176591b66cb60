fjrc_recorder:
  ros__parameters:
    bag_path: runs/latest/bag      # a directory; refused if it exists and is not empty
    # topics: [/joint_states, ...] records only these; absent: every topic of the run except
    # /parameter_events. (An empty list cannot be written here: rcl reads [] as "not set".)
    discovery_period_s: 0.1        # wall time between looks for new topics
    # SCHED_BATCH and cpu_affinity: as in controller.yaml (fjrc-run --loop-cpu keeps the recorder
    # off the loop's CPU)
    batch_scheduling: false
