<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS profile of every fjrc process (fjrc_msgs_bridge.node_params.use_dds_profile, through
     FASTRTPS_DEFAULT_PROFILES_FILE unless that is set). Only what differs from Fast DDS's defaults;
     rmw_fastrtps still applies each topic's ROS QoS (reliability, durability, history, depth). -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <!-- Heartbeats every 0.1 s instead of 3 s: a reader acknowledges, and asks again for a lost
       sample, when one comes (a stopping node waits for the acknowledgements; a lost sample holds
       back the later ones of its topic until then). -->
  <data_writer profile_name="fjrc_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>100000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
