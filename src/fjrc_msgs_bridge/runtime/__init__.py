"""How every fjrc process runs its nodes.

- :mod:`.node`: ``run_node`` (parameters, spin, clean stop), ``NodeStop`` and ``StopRequest`` (a node's
  end), ``LogThrottle``;
- :mod:`.executor`: the executor every process spins with;
- :mod:`.delivery`: a stopping node waits until its subscribers have what it sent;
- :mod:`.scheduling`: where a node's threads run, SCHED_BATCH and SCHED_FIFO, the priority that
  follows the loop's mode;
- :mod:`.latency`: the loop's latency, measured once per period (rolling 99th percentile, missed
  periods) at the simulator and at the controller;
- :mod:`.dds`: the DDS domain a test session or tool takes, and the Fast DDS profile.
"""
