cmake_minimum_required(VERSION 3.8)
project(radar_bias_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/RadarSite.msg"
  "msg/RadarSiteArray.msg"
  "msg/PlotBatch.msg"
  "msg/BiasEstimate.msg"
  "msg/BiasEstimateArray.msg"
  "msg/TrackPlots.msg"
  "msg/TrackAircraft.msg"
  "msg/TrackSmoothed.msg"
  "msg/AsterixRecords.msg"
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
