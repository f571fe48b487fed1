<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS profile of the live pipeline (set FASTRTPS_DEFAULT_PROFILES_FILE to this file;
     `radar-bias pipeline` does). A reliable writer learns that a reader missed samples (a
     busy node's shared-memory port overflowed during a fast replay) from its periodic
     heartbeat; the default period of 3 s then stalls that stream for up to 3 s. 50 ms
     bounds the stall at a cost of 20 tiny messages a second per writer. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="radar_bias_default_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>50000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
