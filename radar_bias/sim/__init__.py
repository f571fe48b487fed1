"""The scenario simulator: scenario files, synthetic and recorded (ADS-B) traffic, radars
with known biases and noise, and scenario bags with their truth.

May import: radar_bias.model, radar_bias.io.
"""
