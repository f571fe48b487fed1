"""Test-wide environment: DDS stays on loopback and every run has its own domain.

Set before anything imports rclpy, so in-process nodes and the subprocesses that tests
start (which inherit os.environ) all use them.
"""
import os
import random

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
if "RADAR_BIAS_TEST_DOMAIN" not in os.environ:
    # one domain per pytest run, so that parallel runs on this machine do not hear each other
    os.environ["RADAR_BIAS_TEST_DOMAIN"] = str(random.SystemRandom().randint(1, 100))
os.environ["ROS_DOMAIN_ID"] = os.environ["RADAR_BIAS_TEST_DOMAIN"]
