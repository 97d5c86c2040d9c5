"""The software-in-the-loop simulator: vessels, AUVs, acoustic ranging, EKF, and their MAVLink."""

import os

# pymavlink picks MAVLink 1 or 2 when first imported; signing and mission_type need 2. Its
# connections parse ArduPilot's dialect, as the autopilot does, rather than the "all" it loads by
# default (a tenth of its import).
os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("MAVLINK_DIALECT", "ardupilotmega")

# Before numpy loads: the simulator's arrays are small, and OpenBLAS's threads (in numpy's and
# scipy's copies) cost start-up and spin a second core beside the world's one.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
