fjrc_recorder:
  ros__parameters:
    bag_path: runs/latest/bag      # a directory; refused if it exists and is not empty
    topics: []                     # empty: every topic of the run (except /parameter_events)
    discovery_period_s: 0.1        # wall time between looks for new topics
