"""The software-in-the-loop simulator: vessels, AUVs, acoustic ranging, EKF, and their MAVLink."""

import os

# pymavlink picks MAVLink 1 or 2 when first imported; signing and mission_type need 2.
os.environ.setdefault("MAVLINK20", "1")
