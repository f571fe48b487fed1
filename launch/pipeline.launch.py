"""Launch the live pipeline on a system ROS 2 install (same graph as ``radar-bias pipeline``):

    ros2 launch radar_bias pipeline.launch.py bag:=/path/to/bag out:=/path/to/record \\
        radar_ids:="[A, B, C_PSR]" rate:=1.0 params:=/path/to/pipeline.yaml

With ``asterix_in:=GROUP:PORT sites:=SITES.yaml`` the live ASTERIX feed replaces the bag
(give ``bag:=""``), and ``asterix_out:=GROUP:PORT`` sends the corrected plots as CAT048.
Every node is its own process; the record node exits once the estimator's final estimate
and every corrected batch are written, and its exit shuts the launch down.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import (DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler,
                            SetEnvironmentVariable)
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    share = get_package_share_directory("radar_bias")
    args = [
        DeclareLaunchArgument("bag", description="rosbag2 directory to replay"),
        DeclareLaunchArgument("out", description="rosbag2 directory to record"),
        DeclareLaunchArgument("radar_ids", description="radar ids of the bag, e.g. [A, B]"),
        DeclareLaunchArgument("rate", default_value="1.0", description="replay rate, 0 = fastest"),
        DeclareLaunchArgument("params", default_value=os.path.join(share, "config", "pipeline.yaml")),
        # ASTERIX proxy (radar-bias pipeline --asterix-in/--asterix-out): GROUP:PORT, "" = off
        DeclareLaunchArgument("asterix_in", default_value="", description="live ASTERIX GROUP:PORT instead of the bag"),
        DeclareLaunchArgument("asterix_out", default_value="", description="send corrected CAT048 to GROUP:PORT"),
        DeclareLaunchArgument("sites", default_value="", description="ASTERIX sites file (with asterix_in)"),
        DeclareLaunchArgument("interface", default_value="", description="interface for the multicast join/sending"),
    ]
    # 50 ms reliable-writer heartbeats (see config/fastdds.xml), unless the caller set a profile
    profile = os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE", os.path.join(share, "config", "fastdds.xml"))
    return LaunchDescription(args + [SetEnvironmentVariable("FASTRTPS_DEFAULT_PROFILES_FILE", profile),
                                     OpaqueFunction(function=_nodes)])


def _nodes(context):
    import yaml
    params = LaunchConfiguration("params").perform(context)
    ids = [str(i) for i in yaml.safe_load(LaunchConfiguration("radar_ids").perform(context))]
    corrected = [f"/radar/{i}/plots_corrected" for i in ids]
    topics = ["/bias/estimates", *corrected, "/diagnostics"]

    def node(name, extra=None):
        return Node(package="radar_bias", executable=name, name=name, output="screen",
                    parameters=[params] + ([extra] if extra else []))

    record = node("record", {"output": LaunchConfiguration("out").perform(context), "topics": topics,
                             "end_stages": ["estimator", "corrector"],
                             "status_stages": ["estimator", "tracker", "association", "corrector", "replay"]})
    replay = node("replay", {"bag": LaunchConfiguration("bag").perform(context),
                             "rate": float(LaunchConfiguration("rate").perform(context)),
                             "wait_subscribers": 2, "exit_when_done": False,
                             "wait_topics": topics[:-1] + ["/tracks/plots", "/tracks/smoothed"]})
    stop = RegisterEventHandler(OnProcessExit(target_action=record, on_exit=[EmitEvent(event=Shutdown())]))
    iface = LaunchConfiguration("interface").perform(context)
    ast_in, ast_out = (LaunchConfiguration(n).perform(context) for n in ("asterix_in", "asterix_out"))
    source = {"source_stage": "asterix_in"} if ast_in else {}
    nodes = [record, node("estimator"), node("tracker"), node("association", source or None),
             node("corrector", {"radar_ids": ids, **source})]
    if ast_in:
        group, port = ast_in.rsplit(":", 1)
        nodes.append(node("asterix_in", {"group": group, "port": int(port), "interface": iface,
                                         "sites_file": LaunchConfiguration("sites").perform(context),
                                         "wait_subscribers": 2, "wait_sites_subscribers": 4 + bool(ast_out),
                                         "wait_topics": topics[:-1] + ["/tracks/plots", "/tracks/smoothed"]}))
    else:
        nodes.append(replay)
    if ast_out:
        host, port = ast_out.rsplit(":", 1)
        nodes.append(node("asterix_out", {"destination": host, "port": int(port), "interface": iface,
                                          "radar_ids": ids}))
    return nodes + [stop]
