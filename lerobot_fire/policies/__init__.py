"""LeRobot policy types of this plugin."""
