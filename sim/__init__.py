"""The software-in-the-loop simulator: vessels, AUVs, acoustic ranging, EKF, and their MAVLink."""
