"""LeRobot policies of this package (one folder per policy, LeRobot's layout)."""
