"""Launch the live pipeline on a system ROS 2 install (same graph as ``radar-bias pipeline``):

    ros2 launch radar_bias pipeline.launch.py bag:=/path/to/bag out:=/path/to/record \\
        radar_ids:="[A, B, C_PSR]" rate:=1.0 params:=/path/to/pipeline.yaml \\
        attempts:=5 window:=120.0 respawn_delay:=0.5 silence:=60.0 stall:=120.0 [association_shards:=2]

With ``asterix_in:=GROUP:PORT sites:=SITES.yaml`` the live ASTERIX feed replaces the bag
(give ``bag:=""``), and ``asterix_out:=GROUP:PORT`` sends the corrected plots as CAT048.
Every node is its own process; the record node exits once the estimator's final estimate
and every corrected batch are written, and its exit shuts the launch down.

Supervision, as ``radar-bias pipeline`` does it (monitoring/supervision.py): the processing
nodes (association, tracker, estimator, corrector) are respawned after ``respawn_delay``
seconds whenever they exit; one that exits more than ``attempts`` times within ``window``
seconds shuts the launch down with its name (its output is on the screen). The
``watchdog`` node reads every node's /diagnostics heartbeat and terminates a node silent
for ``silence`` s or stalled (input waiting, no progress) for ``stall`` s, which the respawn
then restarts. Every start of a node is counted in ``<out>.run/<node>.starts``
(``RADAR_BIAS_RUN_DIR``), which gives the node its ``incarnation`` (heartbeat value, end
markers, track ids of a restarted association); the watchdog's findings are in
``radar_bias/watchdog``. The estimator's ``state_file`` (``<out>.estimator-state.json``) is
what a restarted estimator restores and what the corrector starts from; the tracker's
``renames_file`` (``<out>.tracker-renames.json``) what a restarted tracker does. Difference from
the command: a fixed respawn delay (no doubling).
"""
import os
import time
from collections import deque

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import (DeclareLaunchArgument, EmitEvent, LogInfo, OpaqueFunction, RegisterEventHandler,
                            SetEnvironmentVariable)
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PROCESSING = ("estimator", "tracker", "association", "corrector")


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
        DeclareLaunchArgument("attempts", default_value="5", description="restarts tolerated within window"),
        DeclareLaunchArgument("window", default_value="120.0", description="seconds over which restarts count"),
        DeclareLaunchArgument("respawn_delay", default_value="0.5", description="seconds before a respawn"),
        DeclareLaunchArgument("silence", default_value="60.0", description="watchdog: no heartbeat [s]"),
        DeclareLaunchArgument("stall", default_value="120.0", description="watchdog: input waits, no progress [s]"),
        DeclareLaunchArgument("association_shards", default_value="1",
                              description="association shards by region (tracking/shards.py)"),
    ]
    # 50 ms reliable-writer heartbeats (see config/fastdds.xml), unless the caller set a profile
    profile = os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE", os.path.join(share, "config", "fastdds.xml"))
    return LaunchDescription(args + [SetEnvironmentVariable("FASTRTPS_DEFAULT_PROFILES_FILE", profile),
                                     OpaqueFunction(function=_run_dir),
                                     OpaqueFunction(function=_nodes)])


def _run_dir(context):
    """A fresh <out>.run/ for the start counters of this launch (incarnations)."""
    import shutil
    run = LaunchConfiguration("out").perform(context) + ".run"
    shutil.rmtree(run, ignore_errors=True)
    os.makedirs(run)
    return [SetEnvironmentVariable("RADAR_BIAS_RUN_DIR", run)]


def _nodes(context):
    import yaml
    params = LaunchConfiguration("params").perform(context)
    ids = [str(i) for i in yaml.safe_load(LaunchConfiguration("radar_ids").perform(context))]
    out = LaunchConfiguration("out").perform(context)
    attempts = int(LaunchConfiguration("attempts").perform(context))
    window = float(LaunchConfiguration("window").perform(context))
    delay = float(LaunchConfiguration("respawn_delay").perform(context))
    corrected = [f"/radar/{i}/plots_corrected" for i in ids]
    topics = ["/bias/estimates", *corrected, "/diagnostics"]
    state = {"state_file": out + ".estimator-state.json"}

    shards = int(LaunchConfiguration("association_shards").perform(context))
    names = [f"association_{k}" for k in range(shards)] if shards > 1 else ["association"]

    def node(name, extra=None, respawn=False, executable=None):
        return Node(package="radar_bias", executable=executable or name, name=name, output="screen",
                    parameters=[params] + ([extra] if extra else []),
                    respawn=respawn, respawn_delay=delay if respawn else 0.0)

    record = node("record", {"output": out, "topics": topics, "end_stages": ["estimator", "corrector"],
                             "status_stages": ["estimator", "tracker", *names, "corrector", "replay"]})
    replay = node("replay", {"bag": LaunchConfiguration("bag").perform(context),
                             "rate": float(LaunchConfiguration("rate").perform(context)),
                             "wait_subscribers": shards + 1, "exit_when_done": False,
                             "wait_topics": topics[:-1] + ["/tracks/plots", "/tracks/smoothed"]})
    watchdog = node("watchdog", {"nodes": [n for n in PROCESSING if n != "association"] + names,
                                 "silence_s": float(LaunchConfiguration("silence").perform(context)),
                                 "stall_s": float(LaunchConfiguration("stall").perform(context))})
    stop = RegisterEventHandler(OnProcessExit(target_action=record, on_exit=[EmitEvent(event=Shutdown())]))
    iface = LaunchConfiguration("interface").perform(context)
    ast_in, ast_out = (LaunchConfiguration(n).perform(context) for n in ("asterix_in", "asterix_out"))
    source = {"source_stage": "asterix_in"} if ast_in else {}
    processing = {"estimator": node("estimator", state, respawn=True),
                  "tracker": node("tracker", {"association_shards": shards} if shards > 1 else
                                  {"renames_file": out + ".tracker-renames.json"}, respawn=True),
                  "corrector": node("corrector", {"radar_ids": ids, "end_after_stage": "estimator", **state,
                                                      **source}, respawn=True)}
    if shards > 1:
        # shard k is node association_k: the file's association section, plus its shard
        with open(params) as fh:
            section = ((yaml.safe_load(fh) or {}).get("association") or {}).get("ros__parameters") or {}
        for k, n in enumerate(names):
            processing[n] = node(n, {**section, **source, "shard_count": shards, "shard_index": k},
                                 respawn=True, executable="association")
    else:
        processing["association"] = node("association", source or None, respawn=True)
    actions = [record, *processing.values(), watchdog]
    if ast_in:
        group, port = ast_in.rsplit(":", 1)
        actions.append(node("asterix_in", {"group": group, "port": int(port), "interface": iface,
                                           "sites_file": LaunchConfiguration("sites").perform(context),
                                           "wait_subscribers": shards + 1,
                                           "wait_sites_subscribers": 4 + bool(ast_out),
                                           "wait_topics": topics[:-1] + ["/tracks/plots", "/tracks/smoothed"]}))
    else:
        actions.append(replay)
    if ast_out:
        host, port = ast_out.rsplit(":", 1)
        actions.append(node("asterix_out", {"destination": host, "port": int(port), "interface": iface,
                                            "radar_ids": ids}))
    actions.append(stop)
    for name, action in processing.items():
        failures = deque()

        def on_exit(event, context, name=name, failures=failures):
            # attempts/window as monitoring.supervision.RestartPolicy: more than `attempts`
            # exits within `window` seconds and the node keeps failing
            now = time.monotonic()
            failures.append(now)
            while failures and now - failures[0] > window:
                failures.popleft()
            if len(failures) > attempts:
                return [LogInfo(msg=f"node {name} exited with code {event.returncode} "
                                    f"{len(failures)} times within {window:g} s: stopping the pipeline"),
                        EmitEvent(event=Shutdown(reason=f"node {name} keeps failing"))]
            return [LogInfo(msg=f"node {name} exited with code {event.returncode}; restart "
                                f"{len(failures)} in {delay:g} s")]
        actions.append(RegisterEventHandler(OnProcessExit(target_action=action, on_exit=on_exit)))
    return actions
