std_msgs/Header header
RadarSite[] sites
